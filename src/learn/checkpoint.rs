//! Checkpoints: everything a run needs to continue bit for bit — every
//! network (online and target), the optimizers' moments and step counts, the
//! replay ring, the random streams' positions, the episode counter and the
//! training curve — in one safetensors file. All metadata sits in a single
//! JSON entry (`fmsched.checkpoint`) so that the file's bytes do not depend
//! on hash-map order.

use super::nets::{set_values, values, Adam, CResult};
use crate::error::{Error, Result};
use candle_core::Var;
use rand_chacha::ChaCha8Rng;
use safetensors::tensor::{Dtype, TensorView};
use serde_json::{json, Map, Value};
use std::collections::{BTreeMap, HashMap};
use std::path::Path;

/// Write `bytes` to `path` atomically (a temporary file beside it, then a
/// rename).
pub(crate) fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    let dir = path.parent().unwrap_or_else(|| Path::new("."));
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_else(|| "out".into());
    let tmp = dir.join(format!(".{name}.tmp{}", std::process::id()));
    std::fs::write(&tmp, bytes).map_err(|e| Error::io(tmp.display(), e))?;
    std::fs::rename(&tmp, path).map_err(|e| {
        let _ = std::fs::remove_file(&tmp);
        Error::io(path.display(), e)
    })
}

/// A random stream's state: its seed, stream and word position.
pub(crate) fn rng_state(r: &ChaCha8Rng) -> Value {
    let seed: String = r.get_seed().iter().map(|b| format!("{b:02x}")).collect();
    json!({"seed": seed, "stream": r.get_stream().to_string(), "word_pos": r.get_word_pos().to_string()})
}

/// Rebuild a stream from [`rng_state`].
pub(crate) fn rng_from(v: &Value, what: &str) -> std::result::Result<ChaCha8Rng, String> {
    use rand::SeedableRng;
    let bad = || format!("random stream {what} is malformed");
    let hex = v["seed"].as_str().ok_or_else(bad)?;
    if hex.len() != 64 {
        return Err(bad());
    }
    let mut seed = [0u8; 32];
    for (i, s) in seed.iter_mut().enumerate() {
        *s = u8::from_str_radix(&hex[2 * i..2 * i + 2], 16).map_err(|_| bad())?;
    }
    let stream: u64 = v["stream"]
        .as_str()
        .and_then(|s| s.parse().ok())
        .ok_or_else(bad)?;
    let pos: u128 = v["word_pos"]
        .as_str()
        .and_then(|s| s.parse().ok())
        .ok_or_else(bad)?;
    let mut r = ChaCha8Rng::from_seed(seed);
    r.set_stream(stream);
    r.set_word_pos(pos);
    Ok(r)
}

/// Tensors being assembled for a file.
#[derive(Default)]
pub(crate) struct TensorSet {
    items: BTreeMap<String, (Vec<usize>, Vec<u8>)>,
}

impl TensorSet {
    pub(crate) fn put(&mut self, name: String, shape: Vec<usize>, data: &[f32]) {
        let mut b = Vec::with_capacity(data.len() * 4);
        for x in data {
            b.extend_from_slice(&x.to_le_bytes());
        }
        self.items.insert(name, (shape, b));
    }

    pub(crate) fn put_var(&mut self, name: &str, v: &Var) -> CResult<()> {
        self.put(name.to_string(), v.dims().to_vec(), &values(v)?);
        Ok(())
    }

    pub(crate) fn put_adam(&mut self, opt: &Adam) {
        for (i, (name, v)) in opt.vars.iter().enumerate() {
            let shape = v.dims().to_vec();
            self.put(
                format!("opt.{}.{name}.m", opt.name),
                shape.clone(),
                &opt.m[i],
            );
            self.put(format!("opt.{}.{name}.v", opt.name), shape, &opt.v[i]);
        }
    }

    /// Serialise with `meta` as the single metadata entry `key`.
    pub(crate) fn serialize(&self, key: &str, meta: &Value) -> Result<Vec<u8>> {
        let views = self
            .items
            .iter()
            .map(|(n, (shape, data))| {
                TensorView::new(Dtype::F32, shape.clone(), data)
                    .map(|v| (n.clone(), v))
                    .map_err(|e| Error::Train(format!("tensor {n}: {e}")))
            })
            .collect::<Result<Vec<_>>>()?;
        let mut md = HashMap::new();
        md.insert(key.to_string(), meta.to_string());
        safetensors::tensor::serialize(views, Some(md))
            .map_err(|e| Error::Train(format!("serialising: {e}")))
    }
}

/// A loaded checkpoint: its metadata and tensors.
pub(crate) struct Loaded {
    pub(crate) meta: Map<String, Value>,
    pub(crate) tensors: HashMap<String, (Vec<usize>, Vec<f32>)>,
    pub(crate) file: String,
}

impl Loaded {
    pub(crate) fn read(path: &Path, key: &str) -> Result<Loaded> {
        let file = path.display().to_string();
        let bad = |m: String| Error::Train(format!("checkpoint {file}: {m}"));
        let bytes = std::fs::read(path).map_err(|e| Error::io(&file, e))?;
        let st = safetensors::SafeTensors::deserialize(&bytes).map_err(|e| bad(e.to_string()))?;
        let (_, md) =
            safetensors::SafeTensors::read_metadata(&bytes).map_err(|e| bad(e.to_string()))?;
        let raw = md
            .metadata()
            .as_ref()
            .and_then(|m| m.get(key))
            .ok_or_else(|| bad(format!("no {key} metadata: not an fmsched checkpoint")))?;
        let meta: Value = serde_json::from_str(raw).map_err(|e| bad(format!("metadata: {e}")))?;
        let meta = meta
            .as_object()
            .cloned()
            .ok_or_else(|| bad("metadata is not an object".into()))?;
        let mut tensors = HashMap::new();
        for (name, view) in st.tensors() {
            if view.dtype() != Dtype::F32 {
                return Err(bad(format!("tensor {name} is not F32")));
            }
            let data: Vec<f32> = view
                .data()
                .chunks_exact(4)
                .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
                .collect();
            tensors.insert(name, (view.shape().to_vec(), data));
        }
        Ok(Loaded {
            meta,
            tensors,
            file,
        })
    }

    pub(crate) fn err(&self, m: impl std::fmt::Display) -> Error {
        Error::Train(format!("checkpoint {}: {m}", self.file))
    }

    /// Take tensor `name`, checking its shape.
    pub(crate) fn take(&mut self, name: &str, shape: &[usize]) -> Result<Vec<f32>> {
        let (s, d) = self
            .tensors
            .remove(name)
            .ok_or_else(|| self.err(format!("tensor {name} is missing")))?;
        if s != shape {
            return Err(self.err(format!("tensor {name} has shape {s:?}, expected {shape:?}")));
        }
        Ok(d)
    }

    pub(crate) fn load_var(&mut self, name: &str, v: &Var) -> Result<()> {
        let d = self.take(name, v.dims())?;
        set_values(v, d).map_err(|e| self.err(e))
    }

    pub(crate) fn load_adam(&mut self, opt: &mut Adam, t: u64) -> Result<()> {
        for i in 0..opt.vars.len() {
            let (name, v) = &opt.vars[i];
            let shape = v.dims().to_vec();
            let mname = format!("opt.{}.{name}.m", opt.name);
            let vname = format!("opt.{}.{name}.v", opt.name);
            opt.m[i] = self.take(&mname, &shape)?;
            opt.v[i] = self.take(&vname, &shape)?;
        }
        opt.t = t;
        Ok(())
    }

    pub(crate) fn str(&self, key: &str) -> Result<&str> {
        self.meta
            .get(key)
            .and_then(Value::as_str)
            .ok_or_else(|| self.err(format!("metadata {key} is missing")))
    }

    pub(crate) fn u64(&self, key: &str) -> Result<u64> {
        self.meta
            .get(key)
            .and_then(|v| v.as_str().and_then(|s| s.parse().ok()).or(v.as_u64()))
            .ok_or_else(|| self.err(format!("metadata {key} is missing or not an integer")))
    }
}
