//! Checkpoints: everything a run needs to continue bit for bit — every
//! network (online and target), the optimizers' moments and step counts, the
//! random streams' positions, the episode counter, the training curve and
//! the list of the replay rings' segment files (`super::segments`) — in one
//! safetensors file. All metadata sits in a single JSON entry
//! (`fmsched.checkpoint`) so that the file's bytes do not depend on
//! hash-map order.

use super::nets::{set_values, values, Adam, CResult};
use crate::error::{Error, Result};
use candle_core::Var;
use rand_chacha::ChaCha8Rng;
use safetensors::tensor::{Dtype, Metadata, TensorInfo};
use serde_json::{json, Map, Value};
use std::borrow::Cow;
use std::collections::{BTreeMap, HashMap};
use std::io::Write;
use std::path::Path;

pub(crate) use crate::eval::write_atomic;

/// Remove the temporary files of [`write_atomic`] (and of the policy
/// writer) for `names` in `dir` that a process no longer running left
/// behind (killed while writing). A file of a live process (another run
/// writing there) is left alone; on systems without `/proc` nothing is
/// removed. Returns how many were removed.
pub(crate) fn remove_stale_temps(dir: &Path, names: &[&str]) -> usize {
    remove_stale_temps_where(dir, |name| names.contains(&name))
}

/// [`remove_stale_temps`] for the temporary files of every target name
/// `ours` accepts.
pub(crate) fn remove_stale_temps_where(dir: &Path, ours: impl Fn(&str) -> bool) -> usize {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return 0;
    };
    if !Path::new("/proc/self").exists() {
        return 0;
    }
    let mut removed = 0;
    for e in entries.flatten() {
        let file = e.file_name();
        let Some(file) = file.to_str() else { continue };
        // `.NAME.tmp.PID.N` (write_atomic) or `.NAME.tmpPID.png` (plots).
        let pid = file
            .strip_prefix('.')
            .and_then(|f| f.split_once(".tmp"))
            .filter(|(name, _)| ours(name))
            .and_then(|(_, rest)| {
                let rest = rest.strip_prefix('.').unwrap_or(rest);
                rest.split('.').next()?.parse::<u32>().ok()
            });
        if let Some(pid) = pid {
            let alive = pid == std::process::id() || Path::new(&format!("/proc/{pid}")).exists();
            if !alive && std::fs::remove_file(e.path()).is_ok() {
                removed += 1;
            }
        }
    }
    removed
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

/// Tensors being assembled for a file: the large ones (the replay rings)
/// borrowed, so that a checkpoint streams them into its file without a copy
/// in memory.
#[derive(Default)]
pub(crate) struct TensorSet<'a> {
    items: BTreeMap<String, (Vec<usize>, Cow<'a, [f32]>)>,
}

/// Bytes [`TensorSet::write`] converts and hands to the writer at a time.
const WRITE_CHUNK: usize = 1 << 20;

impl<'a> TensorSet<'a> {
    pub(crate) fn put(&mut self, name: String, shape: Vec<usize>, data: &'a [f32]) {
        self.items.insert(name, (shape, Cow::Borrowed(data)));
    }

    pub(crate) fn put_owned(&mut self, name: String, shape: Vec<usize>, data: Vec<f32>) {
        self.items.insert(name, (shape, Cow::Owned(data)));
    }

    pub(crate) fn put_var(&mut self, name: &str, v: &Var) -> CResult<()> {
        self.put_owned(name.to_string(), v.dims().to_vec(), values(v)?);
        Ok(())
    }

    /// An optimizer's moments, each one flat tensor over its parameters in
    /// order (`opt.{name}.m`, `opt.{name}.v`).
    pub(crate) fn put_adam(&mut self, opt: &'a Adam) {
        self.put(format!("opt.{}.m", opt.name), vec![opt.m.len()], &opt.m);
        self.put(format!("opt.{}.v", opt.name), vec![opt.v.len()], &opt.v);
    }

    /// The file's first bytes: the header's length and the header, with
    /// `meta` as the single metadata entry `key`, built by the safetensors
    /// crate's own `Metadata` exactly as its `serialize` builds it (tensors
    /// by name, the JSON padded with spaces to a multiple of 8 bytes).
    fn header(&self, key: &str, meta: &Value) -> Result<Vec<u8>> {
        let mut offset = 0;
        let infos = self
            .items
            .iter()
            .map(|(name, (shape, data))| {
                let n = data.len() * 4;
                let info = TensorInfo {
                    dtype: Dtype::F32,
                    shape: shape.clone(),
                    data_offsets: (offset, offset + n),
                };
                offset += n;
                (name.clone(), info)
            })
            .collect();
        let mut md = HashMap::new();
        md.insert(key.to_string(), meta.to_string());
        let bad = |e: String| Error::Train(format!("serialising: {e}"));
        let header = Metadata::new(Some(md), infos).map_err(|e| bad(e.to_string()))?;
        let mut json = serde_json::to_string(&header)
            .map_err(|e| bad(e.to_string()))?
            .into_bytes();
        json.resize(json.len().next_multiple_of(8), b' ');
        let mut out = (json.len() as u64).to_le_bytes().to_vec();
        out.extend_from_slice(&json);
        Ok(out)
    }

    /// Write the file into `w`: the header, then every tensor's values as
    /// little-endian bytes, converted a chunk at a time.
    fn write(&self, header: &[u8], w: &mut dyn Write) -> std::io::Result<()> {
        w.write_all(header)?;
        let mut buf = Vec::with_capacity(WRITE_CHUNK);
        for (_, data) in self.items.values() {
            let mut rest: &[f32] = data;
            while !rest.is_empty() {
                let room = ((WRITE_CHUNK - buf.len()) / 4).clamp(1, rest.len());
                let (now, later) = rest.split_at(room);
                for x in now {
                    buf.extend_from_slice(&x.to_le_bytes());
                }
                if buf.len() + 4 > WRITE_CHUNK {
                    w.write_all(&buf)?;
                    buf.clear();
                }
                rest = later;
            }
        }
        w.write_all(&buf)
    }

    /// The whole file in memory, with `meta` as the single metadata entry
    /// `key` (the same bytes [`write_file`](TensorSet::write_file) writes).
    #[cfg(test)]
    pub(crate) fn serialize(&self, key: &str, meta: &Value) -> Result<Vec<u8>> {
        let header = self.header(key, meta)?;
        let mut out = Vec::new();
        self.write(&header, &mut out)
            .map_err(|e| Error::Train(format!("serialising: {e}")))?;
        Ok(out)
    }

    /// Stream the file to `path` ([`crate::eval::write_atomic_with`]), with
    /// `meta` as the single metadata entry `key`.
    #[cfg(test)]
    pub(crate) fn write_file(&self, path: &Path, key: &str, meta: &Value) -> Result<()> {
        self.write_pending(path, key, meta)?.finish()
    }

    /// The file `write_file` writes, up to its temporary file: written but
    /// not yet flushed to the disk nor renamed ([`crate::eval::write_pending`]).
    pub(crate) fn write_pending(
        &self,
        path: &Path,
        key: &str,
        meta: &Value,
    ) -> Result<crate::eval::Pending> {
        let header = self.header(key, meta)?;
        crate::eval::write_pending(path, |w| self.write(&header, w))
    }
}

/// A loaded checkpoint, or another file fmsched writes in the same form
/// (a replay segment, [`super::segments`]): its metadata and tensors.
pub(crate) struct Loaded {
    pub(crate) meta: Map<String, Value>,
    pub(crate) tensors: HashMap<String, (Vec<usize>, Vec<f32>)>,
    pub(crate) file: String,
    /// What the file is, for its errors: `checkpoint`, `replay segment`.
    pub(crate) what: &'static str,
}

/// The metadata entry `key` of a safetensors header (`md`) of a `what`
/// file, as an object.
fn meta_entry(
    md: Option<&HashMap<String, String>>,
    key: &str,
    what: &str,
    bad: impl Fn(String) -> Error,
) -> Result<Map<String, Value>> {
    let raw = md
        .and_then(|m| m.get(key))
        .ok_or_else(|| bad(format!("no {key} metadata: not an fmsched {what}")))?;
    let meta: Value = serde_json::from_str(raw).map_err(|e| bad(format!("metadata: {e}")))?;
    meta.as_object()
        .cloned()
        .ok_or_else(|| bad("metadata is not an object".into()))
}

impl Loaded {
    /// The checkpoint at `path`, its metadata entry `key`.
    pub(crate) fn read(path: &Path, key: &str) -> Result<Loaded> {
        Loaded::read_as(path, key, "checkpoint")
    }

    /// The safetensors file at `path`, a `what` of fmsched's: its metadata
    /// entry `key` (one JSON object) and every tensor, each F32. Errors
    /// name the file as a `what`.
    pub(crate) fn read_as(path: &Path, key: &str, what: &'static str) -> Result<Loaded> {
        let file = path.display().to_string();
        let bad = |m: String| Error::Train(format!("{what} {file}: {m}"));
        let bytes = std::fs::read(path).map_err(|e| Error::io(&file, e))?;
        let st = safetensors::SafeTensors::deserialize(&bytes).map_err(|e| bad(e.to_string()))?;
        let (_, md) =
            safetensors::SafeTensors::read_metadata(&bytes).map_err(|e| bad(e.to_string()))?;
        let meta = meta_entry(md.metadata().as_ref(), key, what, bad)?;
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
            what,
        })
    }

    /// The metadata of the file at `path` and no tensor: only its header
    /// is read (a checkpoint's replay is most of its bytes).
    pub(crate) fn read_head(path: &Path, key: &str) -> Result<Loaded> {
        use std::io::Read;
        let file = path.display().to_string();
        let bad = |m: String| Error::Train(format!("checkpoint {file}: {m}"));
        let io = |e| Error::io(&file, e);
        let mut f = std::fs::File::open(path).map_err(io)?;
        let mut n = [0u8; 8];
        f.read_exact(&mut n).map_err(io)?;
        let n = u64::from_le_bytes(n);
        let len = f.metadata().map_err(io)?.len();
        // The safetensors format's own bound on its header.
        if n > 100_000_000 || n > len.saturating_sub(8) {
            return Err(bad(format!(
                "header of {n} bytes in a file of {len}: not a safetensors file"
            )));
        }
        let mut header = vec![0u8; n as usize];
        f.read_exact(&mut header).map_err(io)?;
        #[derive(serde::Deserialize)]
        struct Head {
            #[serde(rename = "__metadata__")]
            metadata: Option<HashMap<String, String>>,
        }
        let head: Head = serde_json::from_slice(&header)
            .map_err(|e| bad(format!("header: {e}: not a safetensors file")))?;
        Ok(Loaded {
            meta: meta_entry(head.metadata.as_ref(), key, "checkpoint", bad)?,
            tensors: HashMap::new(),
            file,
            what: "checkpoint",
        })
    }

    pub(crate) fn err(&self, m: impl std::fmt::Display) -> Error {
        Error::Train(format!("{} {}: {m}", self.what, self.file))
    }

    /// Take tensor `name`, checking its shape.
    pub(crate) fn take(&mut self, name: &str, shape: &[usize]) -> Result<Vec<f32>> {
        if !self.tensors.contains_key(name) {
            if let Some(old) = self.old_layout() {
                return Err(self.err(format!(
                    "has the per-agent network layout of earlier fmsched versions (tensor {old}: one \
                     network and one optimizer per agent); this version stacks the agents' weights \
                     (tensor {name}) and cannot continue that run. Start it afresh; its \
                     policy.safetensors still loads and can seed a new run with --init"
                )));
            }
        }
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
        let n = opt.m.len();
        opt.m = self.take(&format!("opt.{}.m", opt.name), &[n])?;
        opt.v = self.take(&format!("opt.{}.v", opt.name), &[n])?;
        opt.t = t;
        Ok(())
    }

    /// Whether the file holds the per-agent networks of fmsched before the
    /// batched ones (one `actor.{k}.l1.weight` per agent, one optimizer per
    /// network).
    fn old_layout(&self) -> Option<&str> {
        self.tensors.keys().map(String::as_str).find(|n| {
            n.starts_with("actor.") || n.starts_with("target_actor.") || n.starts_with("critic.")
        })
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

/// A copy of the checkpoint `bytes` with its tensors renamed by `rename`
/// (`None` drops one) and the same metadata: what an older version wrote,
/// for the tests of the refusals.
#[cfg(test)]
pub(crate) fn with_tensors_renamed(
    bytes: &[u8],
    rename: impl Fn(&str) -> Option<String>,
) -> Vec<u8> {
    rewritten(bytes, rename, |_| {})
}

/// A copy of the checkpoint `bytes` with its metadata changed by `edit`.
#[cfg(test)]
pub(crate) fn with_meta_edited(bytes: &[u8], edit: impl Fn(&mut Map<String, Value>)) -> Vec<u8> {
    rewritten(bytes, |n| Some(n.to_string()), edit)
}

#[cfg(test)]
fn rewritten(
    bytes: &[u8],
    rename: impl Fn(&str) -> Option<String>,
    edit: impl Fn(&mut Map<String, Value>),
) -> Vec<u8> {
    let st = safetensors::SafeTensors::deserialize(bytes).unwrap();
    let (_, md) = safetensors::SafeTensors::read_metadata(bytes).unwrap();
    let key = super::trainer::CHECKPOINT_KEY;
    let mut meta: Value =
        serde_json::from_str(md.metadata().as_ref().unwrap().get(key).unwrap()).unwrap();
    edit(meta.as_object_mut().unwrap());
    let mut out = TensorSet::default();
    for (name, view) in st.tensors() {
        let Some(name) = rename(&name) else { continue };
        let data: Vec<f32> = view
            .data()
            .chunks_exact(4)
            .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
            .collect();
        out.put_owned(name, view.shape().to_vec(), data);
    }
    out.serialize(key, &meta).unwrap()
}

#[cfg(test)]
mod tests {
    use super::super::trainer::Trainer;

    fn scratch(tag: &str) -> std::path::PathBuf {
        let d = std::env::temp_dir().join(format!("abi-ckpt-{tag}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        std::fs::create_dir_all(&d).unwrap();
        d
    }

    /// The streamed file is, byte for byte, what the safetensors crate's
    /// own serializer makes of the same tensors and metadata, with tensors
    /// put in any order and one larger than a write chunk.
    #[test]
    fn a_streamed_file_has_the_bytes_of_the_crates_serializer() {
        use safetensors::tensor::TensorView;
        let d = scratch("stream");
        let big: Vec<f32> = (0..(super::WRITE_CHUNK / 4) * 3 + 17)
            .map(|i| (i as f32 * 0.37).sin())
            .collect();
        let small = vec![1.5f32, -0.0, f32::MIN_POSITIVE, 3e38];
        let odd: Vec<f32> = (0..7).map(|i| i as f32 - 3.25).collect();
        let mut ts = super::TensorSet::default();
        ts.put("replay.data".into(), vec![big.len()], &big);
        ts.put_owned("b.small".into(), vec![2, 2], small.clone());
        ts.put("a.odd".into(), vec![7], &odd);
        let meta = serde_json::json!({"format": "test", "curve": [1, 2, 3], "wall_s": 0.25});
        let file = d.join("c.safetensors");
        ts.write_file(&file, "fmsched.test", &meta).unwrap();
        let streamed = std::fs::read(&file).unwrap();
        let bytes = |v: &[f32]| v.iter().flat_map(|x| x.to_le_bytes()).collect::<Vec<u8>>();
        let (b_big, b_small, b_odd) = (bytes(&big), bytes(&small), bytes(&odd));
        let views = vec![
            (
                "replay.data",
                TensorView::new(super::Dtype::F32, vec![big.len()], &b_big).unwrap(),
            ),
            (
                "b.small",
                TensorView::new(super::Dtype::F32, vec![2, 2], &b_small).unwrap(),
            ),
            (
                "a.odd",
                TensorView::new(super::Dtype::F32, vec![7], &b_odd).unwrap(),
            ),
        ];
        let mut md = std::collections::HashMap::new();
        md.insert("fmsched.test".to_string(), meta.to_string());
        let want = safetensors::tensor::serialize(views, Some(md)).unwrap();
        assert_eq!(streamed.len(), want.len());
        assert!(
            streamed == want,
            "the streamed file differs from the crate's bytes"
        );
        assert!(ts.serialize("fmsched.test", &meta).unwrap() == want);
        let names: Vec<_> = std::fs::read_dir(&d)
            .unwrap()
            .flatten()
            .map(|e| e.file_name())
            .collect();
        assert_eq!(names.len(), 1, "{names:?}");
        std::fs::remove_dir_all(&d).unwrap();
    }

    #[test]
    fn write_atomic_leaves_no_temporary_file_on_success_or_failure() {
        let d = scratch("write");
        let f = d.join("checkpoint.safetensors");
        write_atomic(&f, b"one").unwrap();
        write_atomic(&f, b"two").unwrap();
        assert_eq!(std::fs::read(&f).unwrap(), b"two");
        // The rename fails (the target is a non-empty directory): the
        // temporary file must not stay behind.
        let blocked = d.join("curve.csv");
        std::fs::create_dir_all(blocked.join("x")).unwrap();
        assert!(write_atomic(&blocked, b"three").is_err());
        let names: Vec<String> = std::fs::read_dir(&d)
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .collect();
        assert!(!names.iter().any(|n| n.contains(".tmp")), "{names:?}");
        std::fs::remove_dir_all(&d).unwrap();
    }

    #[test]
    fn stale_temporary_files_of_dead_processes_are_removed() {
        let d = scratch("stale");
        // pid 0x7fffffff is not a running process; our own pid is.
        let dead = d.join(".checkpoint.safetensors.tmp.2147483647.0");
        let dead_old = d.join(".curve.csv.tmp2147483647");
        let live = d.join(format!(".policy.safetensors.tmp.{}.9", std::process::id()));
        let other = d.join(".notes.tmp.2147483647.0");
        for f in [&dead, &dead_old, &live, &other] {
            std::fs::write(f, b"x").unwrap();
        }
        if std::path::Path::new("/proc/self").exists() {
            assert_eq!(remove_stale_temps(&d, &crate::learn::OUTPUT_FILES), 2);
            assert!(!dead.exists() && !dead_old.exists());
        }
        assert!(live.exists() && other.exists());
        std::fs::remove_dir_all(&d).unwrap();
    }
    use super::super::{Algo, HyperParams};
    use super::*;
    use crate::env::ObsLayout;
    use std::sync::Arc;

    /// A checkpoint of the per-agent layout (one `actor.{k}` network and
    /// one optimizer per agent) is refused with an error that says why.
    #[test]
    fn an_old_layout_checkpoint_is_refused_with_the_reason() {
        let path = concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/examples/lines/paper-case-study.yaml"
        );
        let line = Arc::new(crate::config::load_line(Path::new(path)).unwrap());
        let h = HyperParams {
            demo: "none".into(),
            hidden: vec![8, 8],
            demand_hidden: 4,
            ..HyperParams::default()
        };
        let mut t = Trainer::new(&line, Algo::ModifiedMaddpg, ObsLayout::Extended, &h, 3).unwrap();
        let bytes = t.checkpoint_bytes().unwrap();
        // The same run's file as the per-agent code wrote it: its names.
        let old = with_tensors_renamed(&bytes, |name| {
            Some(if name.starts_with("stack.") {
                name.replace("stack.g0.actor.l1.w", "actor.0.l1.weight")
                    .replace("stack.actor.l1.w", "actor.0.l1.weight")
                    .replace("stack.", "old.")
            } else {
                name.to_string()
            })
        });
        let dir = std::env::temp_dir().join(format!("fmsched-ckpt-layout-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let file = dir.join("checkpoint.safetensors");
        write_atomic(&file, &old).unwrap();
        let e = t
            .restore(&file)
            .expect_err("the old layout is refused")
            .to_string();
        assert!(e.contains("per-agent network layout"), "{e}");
        assert!(e.contains("actor.0.l1.weight"), "{e}");
        assert!(e.contains("Start it afresh"), "{e}");
        // The new layout restores.
        write_atomic(&file, &bytes).unwrap();
        t.restore(&file).unwrap();
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
