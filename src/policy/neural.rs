//! Trained actors: loading `policy.safetensors` and the plain-Rust forward
//! pass. (Filled in by the learning work.)
