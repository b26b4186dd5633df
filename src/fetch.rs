//! Fetching Menagerie's SO-101 into a git-ignored cache: pinned, verified, atomic, resumable.

use std::fs;
use std::io::Read;
use std::path::{Path, PathBuf};
use std::time::Duration;

use anyhow::{Context, Result, bail};
use serde::{Deserialize, Serialize};

use crate::files::{sha256_hex, write_atomic};

/// The Menagerie commit whose `robotstudio_so101` the pins below describe.
pub const DEFAULT_REF: &str = "191a7ba5e6d5ca0af05303bf725a644bcceffb0c";
/// The CDN mirror of GitHub that real users fetch from.
pub const CDN_TEMPLATE: &str =
    "https://cdn.jsdelivr.net/gh/google-deepmind/mujoco_menagerie@{ref}/robotstudio_so101/{path}";
pub const MODEL_DIR: &str = "robotstudio_so101";
pub const SCENE: &str = "scene_box.xml";

/// A file of the model with its pinned size and sha256.
#[derive(Clone, Copy, Debug)]
pub struct Pin {
    pub path: &'static str,
    pub size: u64,
    pub sha256: &'static str,
}

impl Pin {
    fn is_xml(&self) -> bool {
        self.path.ends_with(".xml")
    }
}

/// Every file the box scene needs. The XMLs define the robot, so a changed hash stops the
/// run; meshes are checked by size first (a rate limiter's HTML page is a few hundred bytes).
pub const FILES: [Pin; 20] = [
    Pin {
        path: "scene_box.xml",
        size: 1592,
        sha256: "4bfb2a286874e513a810bb4e018ad34fa5a3d197f5749fc1511894dcc0bf2912",
    },
    Pin {
        path: "so101.xml",
        size: 15985,
        sha256: "d26b6186598fb08282a4d14056f524cd19ee6ded0902e6b15307786bccd4bea6",
    },
    Pin {
        path: "assets/base_motor_holder_so101_v1.stl",
        size: 1877084,
        sha256: "8cd2f241037ea377af1191fffe0dd9d9006beea6dcc48543660ed41647072424",
    },
    Pin {
        path: "assets/base_so101_v2.stl",
        size: 471584,
        sha256: "bb12b7026575e1f70ccc7240051f9d943553bf34e5128537de6cd86fae33924d",
    },
    Pin {
        path: "assets/motor_holder_so101_base_v1.stl",
        size: 1129384,
        sha256: "31242ae6fb59d8b15c66617b88ad8e9bded62d57c35d11c0c43a70d2f4caa95b",
    },
    Pin {
        path: "assets/motor_holder_so101_wrist_v1.stl",
        size: 1052184,
        sha256: "887f92e6013cb64ea3a1ab8675e92da1e0beacfd5e001f972523540545e08011",
    },
    Pin {
        path: "assets/moving_jaw_so101_gripper_part0_v1.stl",
        size: 50684,
        sha256: "3a92e115d1934d4c45cff808c4eff2ea10361a137a7f89940033a1f8a821b88c",
    },
    Pin {
        path: "assets/moving_jaw_so101_gripper_part1_v1.stl",
        size: 342684,
        sha256: "d10f6c671d26f62988ec95efee9370a0657b5833b3c5f8aad59fd69a87ef2aee",
    },
    Pin {
        path: "assets/moving_jaw_so101_gripper_v1.stl",
        size: 690384,
        sha256: "e8a5dc040b98e27453a5b74f9087d1dbca14589cf9a17c4de7868d5ab98413cd",
    },
    Pin {
        path: "assets/moving_jaw_so101_v1.stl",
        size: 1413584,
        sha256: "785a9dded2f474bc1d869e0d3dae398a3dcd9c0c345640040472210d2861fa9d",
    },
    Pin {
        path: "assets/rotation_pitch_so101_v1.stl",
        size: 883684,
        sha256: "9be900cc2a2bf718102841ef82ef8d2873842427648092c8ed2ca1e2ef4ffa34",
    },
    Pin {
        path: "assets/sts3215_03a_no_horn_v1.stl",
        size: 865884,
        sha256: "75ef3781b752e4065891aea855e34dc161a38a549549cd0970cedd07eae6f887",
    },
    Pin {
        path: "assets/sts3215_03a_v1.stl",
        size: 954084,
        sha256: "a37c871fb502483ab96c256baf457d36f2e97afc9205313d9c5ab275ef941cd0",
    },
    Pin {
        path: "assets/under_arm_so101_v1.stl",
        size: 1975884,
        sha256: "d01d1f2de365651dcad9d6669e94ff87ff7652b5bb2d10752a66a456a86dbc71",
    },
    Pin {
        path: "assets/upper_arm_so101_v1.stl",
        size: 1303484,
        sha256: "475056e03a17e71919b82fd88ab9a0b898ab50164f2a7943652a6b2941bb2d4f",
    },
    Pin {
        path: "assets/waveshare_mounting_plate_so101_v2.stl",
        size: 62784,
        sha256: "e197e24005a07d01bbc06a8c42311664eaeda415bf859f68fa247884d0f1a6e9",
    },
    Pin {
        path: "assets/wrist_roll_follower_so101_camera_mount.stl",
        size: 122884,
        sha256: "58c457b33a26d9c9bb337aa351173e7123f84719a93f486541adef6eba57ae21",
    },
    Pin {
        path: "assets/wrist_roll_follower_so101_gripper_part0_v1.stl",
        size: 73784,
        sha256: "370eb470a6ab48b08febcaeb5274d2bcc91246692532ce12c795fb82977def72",
    },
    Pin {
        path: "assets/wrist_roll_follower_so101_v1.stl",
        size: 1439884,
        sha256: "4b17b410a12d64ec39554abc3e8054d8a97384b2dc4a8d95a5ecb2a93670f5f4",
    },
    Pin {
        path: "assets/wrist_roll_pitch_so101_v2.stl",
        size: 2699784,
        sha256: "6c7ec5525b4d8b9e397a30ab4bb0037156a5d5f38a4adf2c7d943d6c56eda5ae",
    },
];

/// Where the files come from.
#[derive(Clone, Debug, PartialEq)]
pub enum Source {
    /// An URL template with `{ref}` and `{path}` (the CDN by default).
    Template(String),
    /// An HTTP(S) mirror laid out like the Menagerie: `BASE/robotstudio_so101/PATH`.
    HttpMirror(String),
    /// A local copy of the Menagerie (or of its `robotstudio_so101` folder).
    Dir(PathBuf),
}

impl Source {
    /// `--mirror` / `COURSE_CHECK_MIRROR`: an http(s) URL or a directory; none means the CDN.
    pub fn from_mirror(mirror: Option<&str>) -> Result<Source> {
        match mirror.map(str::trim).filter(|m| !m.is_empty()) {
            None => Ok(Source::Template(CDN_TEMPLATE.to_string())),
            Some(m)
                if ["http://", "https://"]
                    .iter()
                    .any(|s| m.get(..s.len()).is_some_and(|p| p.eq_ignore_ascii_case(s))) =>
            {
                // Like a folder, a mirror may be named at the Menagerie or at the model in it
                // (before, the second doubled the model folder in every URL: HTTP 404).
                let base = m.trim_end_matches('/');
                Ok(Source::HttpMirror(
                    base.strip_suffix(&format!("/{MODEL_DIR}")).unwrap_or(base).to_string(),
                ))
            }
            Some(m) => {
                let dir = PathBuf::from(m);
                let model = if dir.join(MODEL_DIR).join(SCENE).is_file() {
                    dir.join(MODEL_DIR)
                } else if dir.join(SCENE).is_file() {
                    dir
                } else {
                    bail!(
                        "mirror {m} has neither {MODEL_DIR}/{SCENE} nor {SCENE}; point --mirror at a copy of the Menagerie"
                    );
                };
                Ok(Source::Dir(model))
            }
        }
    }

    pub fn describe(&self, menagerie_ref: &str) -> String {
        match self {
            Source::Template(t) => t.replace("{ref}", menagerie_ref).replace("/{path}", ""),
            Source::HttpMirror(base) => format!("{base}/{MODEL_DIR}"),
            Source::Dir(dir) => dir.display().to_string(),
        }
    }

    fn location(&self, menagerie_ref: &str, path: &str) -> String {
        match self {
            Source::Template(t) => t.replace("{ref}", menagerie_ref).replace("{path}", path),
            Source::HttpMirror(base) => format!("{base}/{MODEL_DIR}/{path}"),
            Source::Dir(dir) => dir.join(path).display().to_string(),
        }
    }

    /// The file at `path`; over HTTP, at most `max_bytes` of it are read (the pinned size: a
    /// server streaming without end once filled 3 GB of memory before the size check).
    fn get(&self, menagerie_ref: &str, path: &str, max_bytes: u64, retry: &Retry) -> Result<Vec<u8>> {
        let loc = self.location(menagerie_ref, path);
        match self {
            Source::Dir(_) => fs::read(&loc).with_context(|| format!("cannot read {loc}")),
            // A mirror serves one copy whatever the ref; the CDN's path is keyed by it.
            Source::HttpMirror(base) => {
                http_get(&loc, max_bytes, retry, &format!("does {base} hold {MODEL_DIR}/{path}?"))
            }
            Source::Template(_) => http_get(&loc, max_bytes, retry, "is --menagerie-ref right?"),
        }
    }
}

/// What one fetch did, file by file.
#[derive(Debug, Default, Serialize)]
pub struct FetchReport {
    pub model_dir: PathBuf,
    pub scene: PathBuf,
    /// Already in the cache with the right size and hash.
    pub verified: Vec<String>,
    /// Missing, now fetched.
    pub fetched: Vec<String>,
    /// In the cache but wrong (size or hash), now fetched again.
    pub repaired: Vec<String>,
}

// ANCHOR: fetch
/// Makes `<cache>/<ref>/robotstudio_so101/` hold exactly the pinned files, fetching only
/// what is missing or wrong, then writes `manifest.json` beside it.
pub fn fetch(cache: &Path, source: &Source, menagerie_ref: &str, retry: &Retry) -> Result<FetchReport> {
    fetch_watched(cache, source, menagerie_ref, retry, &mut |_, _, _| {})
}

/// [`fetch`], telling `on_file(done, total, path)` as each file is verified or fetched.
pub fn fetch_watched(
    cache: &Path,
    source: &Source,
    menagerie_ref: &str,
    retry: &Retry,
    on_file: &mut dyn FnMut(usize, usize, &str),
) -> Result<FetchReport> {
    check_ref(menagerie_ref)?;
    let root = cache.join(menagerie_ref);
    let model_dir = root.join(MODEL_DIR);
    fs::create_dir_all(model_dir.join("assets"))
        .with_context(|| format!("cannot create the cache folder {}", model_dir.display()))?;
    let mut report =
        FetchReport { scene: model_dir.join(SCENE), model_dir: model_dir.clone(), ..Default::default() };
    for (done, pin) in FILES.iter().enumerate() {
        on_file(done, FILES.len(), pin.path);
        let dest = model_dir.join(pin.path);
        // A fetch killed mid-write leaves only a hidden `.part` file; drop it, never trust it.
        crate::files::sweep_stale(&dest);
        let cached = match fs::read(&dest) {
            Ok(bytes) => Some(check(pin, &bytes).is_ok()),
            Err(_) => None,
        };
        match cached {
            Some(true) => {
                report.verified.push(pin.path.to_string());
                continue;
            }
            Some(false) => report.repaired.push(pin.path.to_string()),
            None => report.fetched.push(pin.path.to_string()),
        }
        let bytes = source.get(menagerie_ref, pin.path, pin.size, retry)?;
        if let Err(why) = check(pin, &bytes) {
            bail!(
                "{} from {} {why} (menagerie ref {menagerie_ref}){}",
                pin.path,
                source.location(menagerie_ref, pin.path),
                if pin.is_xml() { "; the robot definition changed: stopping" } else { "" }
            );
        }
        write_atomic(&dest, &bytes)?;
    }
    // A cache that verified whole keeps its manifest (and the source that filled it): a
    // read-only cache still runs, and a mirror that served nothing is not named as the source.
    if !report.fetched.is_empty() || !report.repaired.is_empty() || !root.join("manifest.json").is_file() {
        write_manifest(&root, source, menagerie_ref)?;
    }
    Ok(report)
}
// ANCHOR_END: fetch

/// Every pinned file's path and sha256: what the verified model folder holds, byte for byte.
fn pinned_sources() -> String {
    FILES.iter().map(|p| format!("{} {}\n", p.sha256, p.path)).collect()
}

impl FetchReport {
    /// Where compiled copies of this model go (`crate::compiled`): beside its folder.
    pub fn compiled_dir(&self) -> PathBuf {
        self.model_dir.with_file_name("compiled")
    }
}

/// Where a course caches the model: `<course root>/cache/menagerie`, git-ignored.
pub fn default_cache(course_root: &Path) -> PathBuf {
    course_root.join("cache").join("menagerie")
}

/// Fetch (or verify) the model, then prove it compiles: what every command starts with.
pub fn fetch_and_load(
    cache: Option<&Path>,
    mirror: Option<&str>,
    menagerie_ref: &str,
) -> Result<(std::sync::Arc<mujoco_rs::prelude::MjModel>, FetchReport)> {
    fetch_and_load_watched(cache, mirror, menagerie_ref, false, &mut |_, _, _| {})
}

/// [`fetch_and_load`] with per-file progress (see [`fetch_watched`]). With `compile`, the XML
/// is compiled even when a matching compiled copy is kept (`crate::compiled`).
pub fn fetch_and_load_watched(
    cache: Option<&Path>,
    mirror: Option<&str>,
    menagerie_ref: &str,
    compile: bool,
    on_file: &mut dyn FnMut(usize, usize, &str),
) -> Result<(std::sync::Arc<mujoco_rs::prelude::MjModel>, FetchReport)> {
    let cache = match cache {
        Some(c) => c.to_path_buf(),
        None => default_cache(&crate::root::find(None)?),
    };
    let source = Source::from_mirror(mirror)?;
    let report = fetch_watched(&cache, &source, menagerie_ref, &Retry::default(), on_file)?;
    let model = if compile {
        crate::compiled::compile(&report.compiled_dir(), &report.scene, &pinned_sources())?
    } else {
        crate::compiled::load(&report.compiled_dir(), &report.scene, &pinned_sources())?
    };
    Ok((model, report))
}

fn check(pin: &Pin, bytes: &[u8]) -> std::result::Result<(), String> {
    if bytes.len() as u64 != pin.size {
        return Err(format!("has {} bytes, expected {}", bytes.len(), pin.size));
    }
    let actual = sha256_hex(bytes);
    if actual != pin.sha256 {
        return Err(format!("has sha256 {actual}, expected {}", pin.sha256));
    }
    Ok(())
}

#[derive(Serialize, Deserialize)]
pub struct Manifest {
    pub menagerie_ref: String,
    pub source: String,
    pub files: Vec<ManifestEntry>,
}

#[derive(Serialize, Deserialize)]
pub struct ManifestEntry {
    pub path: String,
    pub size: u64,
    pub sha256: String,
}

/// The ref names the cache's folder, so it must be one name: a commit, a tag or a branch
/// without '/'. Before, `--menagerie-ref /tmp/x` fetched into /tmp/x, replacing a manifest.json
/// there, and `../../src` wrote into the course's sources.
fn check_ref(menagerie_ref: &str) -> Result<()> {
    let ok = !menagerie_ref.is_empty()
        && menagerie_ref.len() <= 100
        && !menagerie_ref.starts_with(['.', '-'])
        && menagerie_ref.chars().all(|c| c.is_ascii_alphanumeric() || matches!(c, '.' | '_' | '-'));
    if !ok {
        bail!(
            "menagerie ref {menagerie_ref:?} is not one this checker fetches: give a commit hash, a tag or a branch name of letters, digits, '.', '_' and '-' (no '/', not starting with '.' or '-')"
        );
    }
    Ok(())
}

fn write_manifest(root: &Path, source: &Source, menagerie_ref: &str) -> Result<()> {
    let manifest = Manifest {
        menagerie_ref: menagerie_ref.to_string(),
        source: source.describe(menagerie_ref),
        files: FILES
            .iter()
            .map(|p| ManifestEntry {
                path: format!("{MODEL_DIR}/{}", p.path),
                size: p.size,
                sha256: p.sha256.to_string(),
            })
            .collect(),
    };
    let mut json = serde_json::to_string_pretty(&manifest)?;
    json.push('\n');
    write_atomic(&root.join("manifest.json"), json.as_bytes())
}

/// Retry policy for transient HTTP failures (connection errors, stalls, 429, 5xx).
#[derive(Clone, Debug)]
pub struct Retry {
    pub attempts: u32,
    pub first_backoff: Duration,
    /// How long to wait for a connection, or for a server that accepted to start answering;
    /// a body may take four times this.
    pub timeout: Duration,
}

impl Default for Retry {
    fn default() -> Self {
        Retry { attempts: 4, first_backoff: Duration::from_millis(500), timeout: Duration::from_secs(20) }
    }
}

fn http_get(url: &str, max_bytes: u64, retry: &Retry, hint_on_4xx: &str) -> Result<Vec<u8>> {
    let agent: ureq::Agent = ureq::Agent::config_builder()
        .timeout_connect(Some(retry.timeout))
        .timeout_recv_response(Some(retry.timeout))
        .timeout_recv_body(Some(retry.timeout * 4))
        .http_status_as_error(false)
        .build()
        .into();
    let mut backoff = retry.first_backoff;
    let mut last = String::new();
    for attempt in 1..=retry.attempts.max(1) {
        match agent.get(url).call() {
            Ok(mut resp) => {
                let status = resp.status().as_u16();
                if status == 200 {
                    let mut body = Vec::new();
                    match resp.body_mut().as_reader().take(max_bytes + 1).read_to_end(&mut body) {
                        Ok(_) if body.len() as u64 > max_bytes => {
                            bail!(
                                "GET {url} sent more than {max_bytes} bytes, the pinned file's size; stopped reading"
                            )
                        }
                        Ok(_) => return Ok(body),
                        Err(e) => last = format!("body cut off: {e}"),
                    }
                } else if status == 429 || status >= 500 {
                    last = format!("HTTP {status}");
                } else {
                    bail!("GET {url} answered HTTP {status} ({hint_on_4xx})");
                }
            }
            Err(ureq::Error::Timeout(what)) => {
                last = format!("no answer within {:.0?} (timeout: {what})", retry.timeout)
            }
            Err(e) => last = e.to_string(),
        }
        if attempt < retry.attempts {
            std::thread::sleep(backoff);
            backoff *= 2;
        }
    }
    bail!(
        "GET {url} failed {} times, last: {last}; offline? point --mirror at a local copy of the Menagerie",
        retry.attempts
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pins_cover_the_18_meshes_and_two_xmls() {
        assert_eq!(FILES.iter().filter(|p| p.path.ends_with(".stl")).count(), 18);
        assert_eq!(FILES.iter().filter(|p| p.is_xml()).count(), 2);
        assert!(FILES.iter().all(|p| p.sha256.len() == 64 && p.size > 1000));
    }

    #[test]
    fn cdn_url_is_keyed_by_ref() {
        let s = Source::from_mirror(None).unwrap();
        assert_eq!(
            s.location("abc", "assets/x.stl"),
            "https://cdn.jsdelivr.net/gh/google-deepmind/mujoco_menagerie@abc/robotstudio_so101/assets/x.stl"
        );
    }

    #[test]
    fn check_names_sizes_then_hashes() {
        let pin = Pin { path: "a.xml", size: 3, sha256: "00" };
        assert!(check(&pin, b"ab").unwrap_err().contains("2 bytes, expected 3"));
        assert!(check(&pin, b"abc").unwrap_err().contains("sha256 ba7816bf"));
    }
}
