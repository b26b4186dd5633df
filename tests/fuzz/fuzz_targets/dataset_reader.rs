//! The dataset reader and `dataset check` on a corrupted dataset: a valid two-episode dataset
//! with one of its files replaced by, patched with, or truncated to fuzz bytes. Neither may
//! panic; read errors are one line naming a file.
//!
//! Input: byte 0 picks the file, byte 1 the corruption, the rest drives it.
#![no_main]

use std::fs;
use std::path::PathBuf;
use std::sync::OnceLock;

use course_check::dataset::{self, DatasetMeta, Episode};
use libfuzzer_sys::fuzz_target;

const FILES: [&str; 5] = [
    "data/chunk-000/file-000.parquet",
    "meta/info.json",
    "meta/tasks.parquet",
    "meta/episodes/chunk-000/file-000.parquet",
    "meta/stats.json",
];

struct Base {
    root: PathBuf,
    pristine: Vec<Vec<u8>>,
    _dir: tempfile::TempDir,
}

fn base() -> &'static Base {
    static BASE: OnceLock<Base> = OnceLock::new();
    BASE.get_or_init(|| {
        let dir = tempfile::tempdir().expect("temp dir");
        let names = |v: &[&str]| v.iter().map(|s| s.to_string()).collect::<Vec<_>>();
        let meta = DatasetMeta::new(
            "fuzz/base",
            "so101_follower",
            10,
            names(&course_check::sim::OBS_NAMES),
            names(&course_check::sim::JOINTS),
        );
        let episodes: Vec<Episode> = [4usize, 3]
            .iter()
            .enumerate()
            .map(|(e, &n)| Episode {
                task: if e == 0 { "Reach the box." } else { "Push the box." }.to_string(),
                state: (0..n * 9).map(|k| (k as f32 * 0.37 + e as f32).sin()).collect(),
                action: (0..n * 6).map(|k| (k as f32 * 0.21).cos()).collect(),
            })
            .collect();
        let root = dir.path().join("ds");
        dataset::write_dataset(&root, &meta, &episodes).expect("write the base dataset");
        let pristine = FILES.iter().map(|f| fs::read(root.join(f)).expect("base file")).collect();
        Base { root, pristine, _dir: dir }
    })
}

fuzz_target!(|data: &[u8]| {
    if data.len() < 2 {
        return;
    }
    let b = base();
    for (f, bytes) in FILES.iter().zip(&b.pristine) {
        fs::write(b.root.join(f), bytes).expect("restore");
    }
    let which = data[0] as usize % FILES.len();
    let rest = &data[2..];
    let mut bytes = b.pristine[which].clone();
    match data[1] % 4 {
        // Replace the file outright.
        0 => bytes = rest.to_vec(),
        // Patch bytes: (offset u16 le, value) triples, offsets wrapped into the file.
        1 => {
            for ch in rest.chunks_exact(3) {
                let i = u16::from_le_bytes([ch[0], ch[1]]) as usize % bytes.len();
                bytes[i] = ch[2];
            }
        }
        // Truncate.
        2 => {
            let n = rest.first().map_or(0, |&x| x as usize) | rest.get(1).map_or(0, |&x| (x as usize) << 8);
            bytes.truncate(n % bytes.len());
        }
        // Remove the file.
        _ => {
            fs::remove_file(b.root.join(FILES[which])).expect("remove");
            check(b);
            return;
        }
    }
    fs::write(b.root.join(FILES[which]), &bytes).expect("write the corrupt file");
    check(b);
});

fn check(b: &Base) {
    if let Err(e) = dataset::read_dataset(&b.root) {
        let msg = format!("{e:#}");
        assert!(!msg.contains('\n'), "one-line error: {msg:?}");
        assert!(msg.contains(b.root.to_str().unwrap()), "error names a file: {msg}");
    }
    for f in dataset::check::check(&b.root) {
        assert!(!f.to_string().contains('\n'), "one-line finding: {f}");
    }
}
