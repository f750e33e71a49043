//! The replay rings on disk. A checkpoint does not hold the rings (7.9 KB a
//! decision epoch on the six-robot line: 790 MB once both are full) but
//! names the files that do: `replay/{ring}-{tag}-{first}.safetensors` in
//! the run's directory, each one run of consecutive records of one ring
//! (`replay` or `demos`), written once. `tag` is the run's ([`run_tag`],
//! kept by its checkpoint): a fresh run in a folder that holds another
//! run's checkpoint (`--overwrite`) takes a tag other than that
//! checkpoint's, so it never writes over a file the old checkpoint names,
//! and a run stopped before its own first checkpoint leaves the old one
//! resumable. A run resumed from a checkpoint written before runs had tags
//! keeps the names of then, `replay/{ring}-{first}.safetensors`. A save
//! writes only the records stored since the save before (one episode's, a
//! few MB) as new files, and once the new checkpoint is in place removes
//! the files it no longer names (their records have been overwritten in
//! the ring).
//!
//! Records are numbered over the run (`Replay::pushed`): record `g` sits at
//! ring position `g % cap` while it is in the ring, and the ring holds
//! records `pushed - len .. pushed`. A segment is a safetensors file with
//! one tensor, `records` (`[count, stride]`, F32), and one metadata entry
//! (`fmsched.replay`: ring, first, count); the checkpoint lists every
//! segment with a hash of its values, so a file that is missing, cut short
//! or from another run is refused by name, and a segment name written
//! again (a run resumed after a crash plays the same episode again) is
//! replaced atomically before any checkpoint names it.

use super::checkpoint::{Loaded, TensorSet};
use super::replay::Replay;
use crate::error::{Error, Result};
use crate::eval::Pending;
use serde_json::{json, Value};
use std::collections::HashSet;
use std::path::Path;

/// The folder of the segment files, in the run's directory.
pub(crate) const DIR: &str = "replay";
/// A segment file's metadata entry.
const KEY: &str = "fmsched.replay";
/// The rings a checkpoint keeps, in the order it lists them.
pub(crate) const RINGS: [&str; 2] = ["replay", "demos"];

/// One segment file: records `first .. first + count` of a ring.
#[derive(Debug, Clone, PartialEq, Eq)]
pub(crate) struct Segment {
    /// Path relative to the run's directory.
    pub(crate) file: String,
    pub(crate) first: u64,
    pub(crate) count: u64,
    /// [`hash`] of its values.
    pub(crate) hash: u64,
}

impl Segment {
    fn to_json(&self) -> Value {
        json!({
            "file": self.file,
            "first": self.first.to_string(),
            "count": self.count.to_string(),
            "hash": format!("{:016x}", self.hash),
        })
    }

    fn from_json(v: &Value) -> Option<Segment> {
        let num = |k: &str| v.get(k)?.as_str()?.parse::<u64>().ok();
        Some(Segment {
            file: v.get("file")?.as_str()?.to_string(),
            first: num("first")?,
            count: num("count")?,
            hash: u64::from_str_radix(v.get("hash")?.as_str()?, 16).ok()?,
        })
    }
}

/// A 64-bit hash of `values`' bits (four interleaved FNV-1a chains over
/// 32-bit words, so that hashing keeps up with the disk). It tells a
/// segment's records from any other's, not an adversary's.
pub(crate) fn hash(values: &[f32]) -> u64 {
    const PRIME: u64 = 0x0000_0100_0000_01b3;
    let mut h = [
        0xcbf2_9ce4_8422_2325u64,
        0x8422_2325_cbf2_9ce4,
        0x9e37_79b9_7f4a_7c15,
        0x7f4a_7c15_9e37_79b9,
    ];
    let mut chunks = values.chunks_exact(4);
    for c in &mut chunks {
        for k in 0..4 {
            h[k] = (h[k] ^ c[k].to_bits() as u64).wrapping_mul(PRIME);
        }
    }
    for (k, x) in chunks.remainder().iter().enumerate() {
        h[k] = (h[k] ^ x.to_bits() as u64).wrapping_mul(PRIME);
    }
    let mut out = (values.len() as u64).wrapping_mul(PRIME);
    for x in h {
        out = (out ^ x).wrapping_mul(PRIME).rotate_left(29);
    }
    out
}

/// The segments that hold one ring's records, oldest first, each starting
/// where the one before ends.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub(crate) struct RingFiles {
    pub(crate) segments: Vec<Segment>,
}

impl RingFiles {
    /// The ring `name`'s records that no segment holds yet written into new
    /// segment files under `dir`, named with the run's `tag` ([`file_name`];
    /// temporary files, see [`Pending`]: they are to be finished before the
    /// checkpoint that names them). Returns the segments the ring's records
    /// are in from then on (those of `self` whose records are still in the
    /// ring, then the new ones) and the files to finish. One segment per run
    /// of ring positions (two when the new records wrap around the ring's
    /// end). A new segment starts where the last one ends, so no name the
    /// run's checkpoint lists is written again.
    pub(crate) fn write_new(
        &self,
        name: &str,
        tag: Option<&str>,
        ring: &Replay,
        dir: &Path,
    ) -> Result<(RingFiles, Vec<Pending>)> {
        let live = ring.pushed - ring.len as u64;
        let mut segments: Vec<Segment> = self
            .segments
            .iter()
            .filter(|s| s.first + s.count > live)
            .cloned()
            .collect();
        let mut from = segments
            .last()
            .map_or(live, |s| s.first + s.count)
            .max(live);
        if from < ring.pushed {
            std::fs::create_dir_all(dir.join(DIR))
                .map_err(|e| Error::io(dir.join(DIR).display(), e))?;
        }
        let st = ring.lay.stride();
        let mut pending = Vec::new();
        while from < ring.pushed {
            let pos = (from % ring.cap as u64) as usize;
            let count = ((ring.pushed - from) as usize).min(ring.cap - pos);
            let values = &ring.data[pos * st..(pos + count) * st];
            let file = file_name(name, tag, from);
            let mut ts = TensorSet::default();
            ts.put("records".into(), vec![count, st], values);
            let meta = json!({
                "format": "fmsched-replay-segment",
                "fmsched_version": crate::VERSION,
                "ring": name,
                "first": from.to_string(),
                "count": count.to_string(),
            });
            pending.push(ts.write_pending(&dir.join(&file), KEY, &meta)?);
            segments.push(Segment {
                file,
                first: from,
                count: count as u64,
                hash: hash(values),
            });
            from += count as u64;
        }
        Ok((RingFiles { segments }, pending))
    }

    /// The checkpoint's list of the segments.
    pub(crate) fn to_json(&self) -> Value {
        Value::Array(self.segments.iter().map(Segment::to_json).collect())
    }

    /// Fill `ring` (empty, of the run's layout and size) with records
    /// `pushed - len .. pushed` from the segments `list` names (the
    /// checkpoint `c`'s entry for the ring `name`), read from `dir`, as the
    /// ring held them: the same values at the same positions. Every
    /// problem (a gap in the list, a file missing, cut short, of another
    /// shape or with other values) is an error naming the checkpoint, the
    /// ring and the file.
    pub(crate) fn load(
        c: &Loaded,
        name: &str,
        list: &Value,
        ring: &mut Replay,
        dir: &Path,
        (pushed, len): (u64, usize),
    ) -> Result<RingFiles> {
        let bad = |m: String| c.err(format!("{name} segments: {m}"));
        if len > ring.cap || (len as u64) > pushed || (len < ring.cap && len as u64 != pushed) {
            return Err(bad(format!(
                "{len} records of {pushed} stored do not fit a ring of {}",
                ring.cap
            )));
        }
        let segments = list
            .as_array()
            .and_then(|a| a.iter().map(Segment::from_json).collect::<Option<Vec<_>>>())
            .ok_or_else(|| bad("the list is malformed".into()))?;
        let live = pushed - len as u64;
        let mut next = segments.first().map_or(live, |s| s.first);
        for s in &segments {
            if s.first != next || s.count == 0 {
                return Err(bad(format!(
                    "{} holds records from {}, the one before ends at {next}",
                    s.file, s.first
                )));
            }
            next = s.first + s.count;
        }
        let first = segments.first().map_or(live, |s| s.first);
        if len > 0 && (first > live || next != pushed) {
            return Err(bad(format!(
                "they hold records {first} .. {next}, the ring holds {live} .. {pushed}"
            )));
        }
        let st = ring.lay.stride();
        ring.data = Vec::with_capacity(len * st);
        ring.len = 0;
        ring.pos = (live % ring.cap as u64) as usize;
        ring.pushed = live;
        for s in segments.iter().filter(|s| s.first + s.count > live) {
            let values =
                read_segment(&dir.join(&s.file), name, s, st).map_err(|e| bad(e.to_string()))?;
            let skip = live.saturating_sub(s.first) as usize;
            for rec in values.chunks_exact(st).skip(skip) {
                ring.push_raw(rec);
            }
        }
        debug_assert_eq!((ring.pushed, ring.len), (pushed, len));
        Ok(RingFiles { segments })
    }

    /// Every segment file's path relative to the run's directory.
    pub(crate) fn files(&self) -> impl Iterator<Item = &str> {
        self.segments.iter().map(|s| s.file.as_str())
    }
}

/// The values of the segment file at `path`, checked against the
/// checkpoint's entry `s` for the ring `name` (`stride` floats a record).
fn read_segment(path: &Path, name: &str, s: &Segment, stride: usize) -> Result<Vec<f32>> {
    let mut f = Loaded::read_as(path, KEY, "replay segment")?;
    let said = |k: &str| f.meta.get(k).and_then(Value::as_str).unwrap_or("");
    if said("ring") != name || said("first") != s.first.to_string() {
        return Err(f.err(format!(
            "holds ring {:?} from record {:?}, the checkpoint names ring {name} from {}",
            said("ring"),
            said("first"),
            s.first
        )));
    }
    let (shape, values) = f
        .tensors
        .remove("records")
        .ok_or_else(|| f.err("no tensor records"))?;
    let want = [s.count as usize, stride];
    if shape != want {
        return Err(f.err(format!(
            "records are {shape:?}, the checkpoint wants {want:?}"
        )));
    }
    if hash(&values) != s.hash {
        return Err(f.err(
            "its records are not those the checkpoint saved (another run's, or changed since)",
        ));
    }
    Ok(values)
}

/// The path, relative to the run's directory, of the segment of the ring
/// `ring` whose first record is `first`, in the run tagged `tag`
/// ([`run_tag`]): `replay/{ring}-{tag}-{first}.safetensors`, or
/// `replay/{ring}-{first}.safetensors` for a run whose checkpoint was
/// written before runs had tags (`None`), which keeps naming its segments
/// so.
pub(crate) fn file_name(ring: &str, tag: Option<&str>, first: u64) -> String {
    match tag {
        Some(tag) => format!("{DIR}/{ring}-{tag}-{first:012}.safetensors"),
        None => format!("{DIR}/{ring}-{first:012}.safetensors"),
    }
}

/// Hex digits of a run's tag.
const TAG_DIGITS: usize = 16;

/// The tag of a fresh run's segment names: a 64-bit hash, as
/// [`TAG_DIGITS`] hex digits, of `identity` (what the run is: the fmsched
/// version, algorithm, layout, line, seed, hyper-parameters and
/// demonstrator) and of its starting weights `params` (which `--init`
/// changes), so that a run's checkpoint stays the same bytes for the same
/// seed. Two runs of different tags never write the same file name. Two
/// runs of one tag may still cut their records into other segments (the
/// hyper-parameter `checkpoint_every` and `--episodes` are not part of the
/// identity), so a fresh run never takes the tag of the checkpoint already
/// in its folder (`Trainer::tag_fresh_run`).
pub(crate) fn run_tag<'a>(identity: &str, params: impl IntoIterator<Item = &'a [f32]>) -> String {
    // FNV-1a over the identity's bytes and the weights' hashes, then
    // SplitMix64's finaliser so that every digit depends on every byte.
    const PRIME: u64 = 0x0000_0100_0000_01b3;
    let mut h = 0xcbf2_9ce4_8422_2325u64;
    let words = params.into_iter().map(|p| hash(p).to_le_bytes());
    for b in identity
        .bytes()
        .chain([0xff])
        .chain(words.flat_map(|w| w.into_iter()))
    {
        h = (h ^ b as u64).wrapping_mul(PRIME);
    }
    h = (h ^ (h >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    h = (h ^ (h >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    h ^= h >> 31;
    format!("{h:0w$x}", w = TAG_DIGITS)
}

/// Whether `s` is a run's tag as [`run_tag`] writes it.
pub(crate) fn is_tag(s: &str) -> bool {
    s.len() == TAG_DIGITS && s.bytes().all(|b| matches!(b, b'0'..=b'9' | b'a'..=b'f'))
}

/// Whether `file` (a name in [`DIR`]) is a segment file's name, with a
/// run's tag or without ([`file_name`]).
fn is_segment_name(file: &str) -> bool {
    let number = |n: &str| !n.is_empty() && n.bytes().all(|b| b.is_ascii_digit());
    RINGS.iter().any(|ring| {
        file.strip_prefix(ring)
            .and_then(|r| r.strip_prefix('-'))
            .and_then(|r| r.strip_suffix(".safetensors"))
            .is_some_and(|r| match r.split_once('-') {
                Some((tag, n)) => is_tag(tag) && number(n),
                None => number(r),
            })
    })
}

/// Remove the segment files in `dir`'s [`DIR`] that `keep` (paths
/// relative to `dir`) does not name, once the checkpoint that names `keep`
/// is in place; files of other names are left alone. Returns how many
/// were removed.
pub(crate) fn remove_unlisted<'a>(dir: &Path, keep: impl IntoIterator<Item = &'a str>) -> usize {
    let keep: HashSet<&str> = keep.into_iter().collect();
    let Ok(entries) = std::fs::read_dir(dir.join(DIR)) else {
        return 0;
    };
    let mut removed = 0;
    for e in entries.flatten() {
        let name = e.file_name();
        let Some(name) = name.to_str() else { continue };
        let rel = format!("{DIR}/{name}");
        if is_segment_name(name)
            && !keep.contains(rel.as_str())
            && std::fs::remove_file(e.path()).is_ok()
        {
            removed += 1;
        }
    }
    removed
}

/// Remove the temporary segment files a killed process left in `dir`'s
/// [`DIR`] (see [`super::checkpoint::remove_stale_temps`]).
pub(crate) fn remove_stale_temps(dir: &Path) -> usize {
    super::checkpoint::remove_stale_temps_where(&dir.join(DIR), is_segment_name)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::learn::replay::Layout;
    use std::collections::HashMap;

    /// A run's tag.
    const TAG: &str = "0123456789abcdef";

    const LAY: Layout = Layout {
        s: 3,
        d: 1,
        k: 2,
        o: 2,
        a: 3,
    };

    fn scratch(name: &str) -> std::path::PathBuf {
        let d = std::env::temp_dir().join(format!("fmsched-seg-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        std::fs::create_dir_all(&d).unwrap();
        d
    }

    fn checkpoint() -> Loaded {
        Loaded {
            meta: Default::default(),
            tensors: HashMap::new(),
            file: "run/checkpoint.safetensors".into(),
            what: "checkpoint",
        }
    }

    /// Store `n` records whose values tell their number over the run.
    fn push(ring: &mut Replay, n: usize) {
        for _ in 0..n {
            let g = ring.pushed as f32;
            let rec: Vec<f32> = (0..LAY.stride()).map(|i| g + i as f32 / 100.0).collect();
            ring.push_raw(&rec);
        }
    }

    fn on_disk(dir: &Path) -> Vec<String> {
        let mut names: Vec<String> = std::fs::read_dir(dir.join(DIR))
            .map(|d| {
                d.flatten()
                    .map(|e| format!("{DIR}/{}", e.file_name().to_string_lossy()))
                    .collect()
            })
            .unwrap_or_default();
        names.sort();
        names
    }

    /// Saves after episodes shorter and longer than the ring (wrapping
    /// inside a save and between two) write only the records stored since
    /// the save before, leave on the disk only the files the list names,
    /// and a load gives the ring back as it was, position by position.
    #[test]
    fn a_save_writes_only_the_new_records_and_a_load_gives_the_ring_back() {
        let dir = scratch("roundtrip");
        let mut ring = Replay::new(LAY, 10, 1, 0.9);
        let mut files = RingFiles::default();
        for episode in [4, 3, 0, 7, 12, 25, 1, 9] {
            let before = ring.pushed;
            push(&mut ring, episode);
            let (next, pending) = files.write_new("replay", Some(TAG), &ring, &dir).unwrap();
            let new: u64 = next
                .segments
                .iter()
                .filter(|s| s.first >= before)
                .map(|s| s.count)
                .sum();
            assert_eq!(new, (episode as u64).min(10), "episode of {episode}");
            // One file per run of ring positions: at most two a save.
            let written = next.segments.iter().filter(|s| s.first >= before).count();
            assert!(pending.len() == written && written <= 2, "{written} files");
            for p in pending {
                p.finish().unwrap();
            }
            remove_unlisted(&dir, next.files());
            files = next;
            let mut listed: Vec<String> = files.files().map(str::to_string).collect();
            listed.sort();
            assert_eq!(on_disk(&dir), listed);
            // Only the oldest segment may hold records the ring has lost.
            let held: u64 = files.segments.iter().map(|s| s.count).sum();
            let first = files.segments.first().map_or(0, |s| s.count);
            assert!(held - (ring.len as u64) < first.max(1));
            let mut back = Replay::new(LAY, 10, 1, 0.9);
            let c = checkpoint();
            let loaded = RingFiles::load(
                &c,
                "replay",
                &files.to_json(),
                &mut back,
                &dir,
                (ring.pushed, ring.len),
            )
            .unwrap();
            assert_eq!(loaded, files);
            assert_eq!(
                (back.pushed, back.len, back.pos),
                (ring.pushed, ring.len, ring.pos)
            );
            assert!(back.data == ring.data, "after {} records", ring.pushed);
        }
        std::fs::remove_dir_all(&dir).unwrap();
    }

    /// A missing, changed or foreign segment, and a gap in the list, are
    /// refused naming the checkpoint, the ring and the file.
    #[test]
    fn a_missing_changed_or_foreign_segment_is_refused_by_name() {
        let dir = scratch("refused");
        let mut ring = Replay::new(LAY, 10, 1, 0.9);
        let mut files = RingFiles::default();
        for episode in [3, 3, 3] {
            push(&mut ring, episode);
            let (next, pending) = files.write_new("replay", Some(TAG), &ring, &dir).unwrap();
            pending.into_iter().for_each(|p| p.finish().unwrap());
            files = next;
        }
        let c = checkpoint();
        let load = |list: &Value, name: &str| {
            let mut back = Replay::new(LAY, 10, 1, 0.9);
            RingFiles::load(&c, name, list, &mut back, &dir, (ring.pushed, ring.len))
                .unwrap_err()
                .to_string()
        };
        let second = dir.join(&files.segments[1].file);
        let kept = std::fs::read(&second).unwrap();
        // Another ring's name for the same records.
        let e = load(&files.to_json(), "demos");
        assert!(
            e.contains("run/checkpoint.safetensors") && e.contains("demos segments"),
            "{e}"
        );
        assert!(
            e.contains("replay-0123456789abcdef-000000000000.safetensors") && e.contains("ring"),
            "{e}"
        );
        // A gap in the list.
        let mut gap = files.clone();
        gap.segments.remove(1);
        let e = load(&gap.to_json(), "replay");
        assert!(
            e.contains("replay-0123456789abcdef-000000000006.safetensors")
                && e.contains("ends at 3"),
            "{e}"
        );
        // One value changed.
        let mut changed = kept.clone();
        let last = changed.len() - 1;
        changed[last] ^= 1;
        std::fs::write(&second, &changed).unwrap();
        let e = load(&files.to_json(), "replay");
        assert!(
            e.contains(&second.display().to_string()) && e.contains("not those"),
            "{e}"
        );
        // Cut short.
        std::fs::write(&second, &kept[..kept.len() - 4]).unwrap();
        let e = load(&files.to_json(), "replay");
        assert!(e.contains(&second.display().to_string()), "{e}");
        // Missing.
        std::fs::remove_file(&second).unwrap();
        let e = load(&files.to_json(), "replay");
        assert!(e.contains(&second.display().to_string()), "{e}");
        // Records the ring does not hold.
        std::fs::write(&second, &kept).unwrap();
        let mut back = Replay::new(LAY, 10, 1, 0.9);
        let e = RingFiles::load(&c, "replay", &files.to_json(), &mut back, &dir, (12, 10))
            .unwrap_err()
            .to_string();
        assert!(e.contains("the ring holds 2 .. 12"), "{e}");
        std::fs::remove_dir_all(&dir).unwrap();
    }

    /// Only segment names, with a run's tag or without, are removed: other
    /// files in the folder stay, and temporary segment files of a dead
    /// process go.
    #[test]
    fn only_unlisted_segment_files_and_dead_temporaries_are_removed() {
        let dir = scratch("names");
        std::fs::create_dir_all(dir.join(DIR)).unwrap();
        let gone = [
            "replay-000000000000.safetensors",
            "replay-0123456789abcdef-000000000000.safetensors",
            "demos-fedcba9876543210-000000000010.safetensors",
        ];
        let kept = [
            "demos-000000000010.safetensors",
            "replay-0123456789abcdef-000000000007.safetensors",
            "replay-.safetensors",
            "replay-12x.safetensors",
            "replay-0123456789ABCDEF-000000000000.safetensors",
            "replay-0123456789abcde-000000000000.safetensors",
            "replay-0123456789abcdef-.safetensors",
            "notes.txt",
        ];
        let temps = [
            ".replay-000000000020.safetensors.tmp.2147483647.0",
            ".demos-0123456789abcdef-000000000020.safetensors.tmp.2147483647.0",
        ];
        for f in gone.iter().chain(&kept).chain(&temps) {
            std::fs::write(dir.join(DIR).join(f), b"x").unwrap();
        }
        assert_eq!(
            remove_unlisted(
                &dir,
                [
                    "replay/demos-000000000010.safetensors",
                    "replay/replay-0123456789abcdef-000000000007.safetensors"
                ]
            ),
            gone.len()
        );
        if Path::new("/proc/self").exists() {
            assert_eq!(remove_stale_temps(&dir), temps.len());
        }
        let mut want: Vec<String> = kept.iter().map(|f| format!("{DIR}/{f}")).collect();
        want.sort();
        assert_eq!(on_disk(&dir), want);
        std::fs::remove_dir_all(&dir).unwrap();
    }

    /// A tag is 16 hex digits, the same for the same run and another for
    /// another identity or other starting weights; segment names carry it.
    #[test]
    fn a_run_tag_tells_runs_apart_and_names_their_segments() {
        let w: Vec<f32> = (0..50).map(|i| i as f32 * 0.1).collect();
        let mut w2 = w.clone();
        w2[49] = -1.0;
        let a = run_tag("seed 1", [w.as_slice()]);
        assert!(is_tag(&a), "{a}");
        assert_eq!(a, run_tag("seed 1", [w.as_slice()]));
        assert_ne!(a, run_tag("seed 2", [w.as_slice()]));
        assert_ne!(a, run_tag("seed 1", [w2.as_slice()]));
        assert_ne!(a, run_tag("seed 1", [&w[..25], &w[25..]]));
        assert!(!is_tag("0123456789ABCDEF") && !is_tag("0123456789abcde"));
        assert_eq!(
            file_name("demos", Some(&a), 42),
            format!("replay/demos-{a}-000000000042.safetensors")
        );
        assert_eq!(
            file_name("demos", None, 42),
            "replay/demos-000000000042.safetensors"
        );
        for f in [
            file_name("demos", Some(&a), 42),
            file_name("replay", None, 0),
        ] {
            assert!(is_segment_name(f.strip_prefix("replay/").unwrap()), "{f}");
        }
    }

    #[test]
    fn the_hash_tells_one_value_and_the_length_apart() {
        let a: Vec<f32> = (0..37).map(|i| i as f32).collect();
        let mut b = a.clone();
        b[36] = 36.5;
        assert_ne!(hash(&a), hash(&b));
        assert_ne!(hash(&a), hash(&a[..36]));
        let mut c = a.clone();
        c.swap(0, 1);
        assert_ne!(hash(&a), hash(&c));
        assert_eq!(hash(&a), hash(&a.clone()));
    }
}
