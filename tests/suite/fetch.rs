//! Fetching the model: from a directory, over loopback HTTP, repairing a corrupt cache, and
//! stopping on a changed robot definition.

use crate::common;

use std::fs;
use std::sync::atomic::Ordering;
use std::time::Duration;

use course_check::fetch::{self, FILES, Retry, Source};

fn quick_retry() -> Retry {
    Retry { attempts: 3, first_backoff: Duration::from_millis(10), timeout: Duration::from_secs(20) }
}

#[test]
fn fetches_from_a_directory_then_verifies_without_refetching() {
    let cache = tempfile::tempdir().unwrap();
    let source = Source::from_mirror(Some(common::mirror().to_str().unwrap())).unwrap();
    let first = fetch::fetch(cache.path(), &source, "testref", &quick_retry()).unwrap();
    assert_eq!(first.fetched.len(), 20);
    assert!(first.verified.is_empty());
    let second = fetch::fetch(cache.path(), &source, "testref", &quick_retry()).unwrap();
    assert_eq!(second.verified.len(), 20);
    assert!(second.fetched.is_empty() && second.repaired.is_empty());

    // MuJoCo compiles what was fetched: the final proof.
    let model = course_check::sim::load_scene(&second.scene).unwrap();
    assert_eq!((model.ffi().nu, model.ffi().nq), (6, 13));

    let manifest: serde_json::Value =
        serde_json::from_str(&fs::read_to_string(cache.path().join("testref/manifest.json")).unwrap())
            .unwrap();
    assert_eq!(manifest["menagerie_ref"], "testref");
    assert_eq!(manifest["files"].as_array().unwrap().len(), 20);
    assert_eq!(manifest["files"][1]["sha256"], FILES[1].sha256);

    // A cache that verifies whole keeps its manifest: a source that serves nothing (a dead
    // port) is not recorded as where the files came from, and a read-only cache still works.
    let before = fs::read_to_string(cache.path().join("testref/manifest.json")).unwrap();
    let dead = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    let url = format!("http://{}", dead.local_addr().unwrap());
    drop(dead);
    let third = fetch::fetch(cache.path(), &Source::HttpMirror(url), "testref", &quick_retry()).unwrap();
    assert_eq!(third.verified.len(), 20);
    assert_eq!(fs::read_to_string(cache.path().join("testref/manifest.json")).unwrap(), before);
}

#[test]
fn a_ref_that_is_not_one_name_is_refused_and_nothing_written() {
    let cache = tempfile::tempdir().unwrap();
    let elsewhere = tempfile::tempdir().unwrap();
    let outside = elsewhere.path().join("someones");
    let source = Source::from_mirror(Some(common::mirror().to_str().unwrap())).unwrap();
    // Before, the ref was joined onto the cache: an absolute path or '..' fetched anywhere.
    for r in [outside.to_str().unwrap(), "../../src", "", "a/b", ".hidden", "-x", "main branch"] {
        let err = fetch::fetch(cache.path(), &source, r, &quick_retry()).unwrap_err().to_string();
        assert!(
            err.contains("is not one this checker fetches: give a commit hash, a tag or a branch name"),
            "{r:?}: {err}"
        );
    }
    assert_eq!(fs::read_dir(cache.path()).unwrap().count(), 0, "nothing written in the cache");
    assert!(!outside.exists(), "nothing written outside it");
    for r in ["191a7ba5e6d5ca0af05303bf725a644bcceffb0c", "v1.2", "main", "release_3-x"] {
        assert!(fetch::fetch(cache.path(), &source, r, &quick_retry()).is_ok(), "{r}");
    }
}

#[test]
fn a_server_sending_more_than_the_pinned_size_is_cut_off() {
    // Before, the whole body was read into memory before the size check: an endless stream
    // once filled 3 GB. Now the read stops one byte past the pinned size.
    let root = tempfile::tempdir().unwrap();
    common::copy_dir(&common::mirror().join("robotstudio_so101"), &root.path().join("robotstudio_so101"));
    let mesh = root.path().join("robotstudio_so101/assets/base_so101_v2.stl");
    let mut bytes = fs::read(&mesh).unwrap();
    bytes.extend(std::iter::repeat_n(0u8, 4 << 20));
    fs::write(&mesh, bytes).unwrap();
    let server = common::serve(root.path().to_path_buf(), 0, 100);
    let cache = tempfile::tempdir().unwrap();
    let err =
        fetch::fetch(cache.path(), &Source::HttpMirror(server.url.clone()), "r", &quick_retry()).unwrap_err();
    let msg = format!("{err:#}");
    let pinned = FILES.iter().find(|f| f.path == "assets/base_so101_v2.stl").unwrap().size;
    assert!(
        msg.contains(&format!("sent more than {pinned} bytes, the pinned file's size; stopped reading")),
        "{msg}"
    );
    assert!(!msg.contains('\n'), "{msg}");
}

#[test]
fn fetches_over_loopback_http_with_retries() {
    // The first two requests get a 503; the retry with backoff must ride over them.
    let server = common::serve(common::mirror(), 2, 100);
    let cache = tempfile::tempdir().unwrap();
    let source = Source::from_mirror(Some(&server.url)).unwrap();
    assert!(matches!(source, Source::HttpMirror(_)));
    let report = fetch::fetch(cache.path(), &source, "r", &quick_retry()).unwrap();
    assert_eq!(report.fetched.len(), 20);
    assert_eq!(server.requests.load(Ordering::SeqCst), 22);
    let bytes = fs::read(report.model_dir.join("so101.xml")).unwrap();
    assert_eq!(course_check::files::sha256_hex(&bytes), FILES[1].sha256);
}

#[test]
fn an_http_mirror_may_be_named_either_way_and_a_missing_file_says_where() {
    let server = common::serve(common::mirror(), 0, 100);
    // The scheme in capitals, and the URL at the model's folder rather than the Menagerie's.
    let at_model = format!("{}/robotstudio_so101/", server.url.replacen("http://", "HTTP://", 1));
    let source = Source::from_mirror(Some(&at_model)).unwrap();
    assert!(
        matches!(&source, Source::HttpMirror(base) if !base.ends_with("robotstudio_so101")),
        "{source:?}"
    );
    let cache = tempfile::tempdir().unwrap();
    assert_eq!(fetch::fetch(cache.path(), &source, "r", &quick_retry()).unwrap().fetched.len(), 20);
    // A mirror that lacks the model: the hint is about the mirror, not the ref it ignores.
    let empty = tempfile::tempdir().unwrap();
    let server = common::serve(empty.path().to_path_buf(), 0, 100);
    let cache = tempfile::tempdir().unwrap();
    let err =
        fetch::fetch(cache.path(), &Source::HttpMirror(server.url.clone()), "r", &quick_retry()).unwrap_err();
    let msg = format!("{err:#}");
    assert!(
        msg.contains(&format!("answered HTTP 404 (does {} hold robotstudio_so101/", server.url)),
        "{msg}"
    );
}

#[test]
fn a_template_url_keyed_by_ref_is_what_the_cdn_path_uses() {
    // The CDN path: the same code with a {ref}/{path} template, pointed at loopback.
    let root = tempfile::tempdir().unwrap();
    let served = root.path().join("gh/mujoco_menagerie@myref/robotstudio_so101");
    common::copy_dir(&common::mirror().join("robotstudio_so101"), &served);
    let server = common::serve(root.path().to_path_buf(), 0, 100);
    let template = format!("{}/gh/mujoco_menagerie@{{ref}}/robotstudio_so101/{{path}}", server.url);
    let cache = tempfile::tempdir().unwrap();
    let report = fetch::fetch(cache.path(), &Source::Template(template), "myref", &quick_retry()).unwrap();
    assert_eq!(report.fetched.len(), 20);
}

#[test]
fn a_corrupt_cached_mesh_is_detected_and_fetched_again() {
    let cache = tempfile::tempdir().unwrap();
    let source = Source::from_mirror(Some(common::mirror().to_str().unwrap())).unwrap();
    let report = fetch::fetch(cache.path(), &source, "r", &quick_retry()).unwrap();
    let mesh = report.model_dir.join("assets/base_so101_v2.stl");
    // Same size, one flipped byte: only the hash can tell.
    let mut bytes = fs::read(&mesh).unwrap();
    bytes[100] ^= 0xff;
    fs::write(&mesh, &bytes).unwrap();
    // And one replaced by an HTML error page, as a rate limiter would leave it.
    fs::write(report.model_dir.join("assets/sts3215_03a_v1.stl"), "<html>429</html>").unwrap();
    let again = fetch::fetch(cache.path(), &source, "r", &quick_retry()).unwrap();
    assert_eq!(again.repaired, vec!["assets/base_so101_v2.stl", "assets/sts3215_03a_v1.stl"]);
    assert_eq!(course_check::files::sha256_hex(&fs::read(&mesh).unwrap()), FILES[3].sha256);
}

#[test]
fn a_changed_xml_stops_the_run_naming_file_hashes_and_ref() {
    let mirror = tempfile::tempdir().unwrap();
    common::copy_dir(&common::mirror().join("robotstudio_so101"), &mirror.path().join("robotstudio_so101"));
    let xml = mirror.path().join("robotstudio_so101/so101.xml");
    let text = fs::read_to_string(&xml).unwrap().replace("998.22", "998.23");
    fs::write(&xml, text).unwrap();

    let cache = tempfile::tempdir().unwrap();
    let out = std::process::Command::new(common::bin())
        .args(["fetch", "--menagerie-ref", "someref", "--cache"])
        .arg(cache.path())
        .arg("--mirror")
        .arg(mirror.path())
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert_eq!(err.lines().count(), 1, "one line: {err}");
    assert!(err.contains("so101.xml"), "{err}");
    assert!(err.contains(FILES[1].sha256), "{err}");
    assert!(err.contains("someref"), "{err}");
    assert!(!err.contains("panicked"), "{err}");
    // Nothing untrusted was left in the cache.
    assert!(!cache.path().join("someref/robotstudio_so101/so101.xml").exists());
}

#[test]
fn an_unreachable_source_is_a_one_line_error_not_a_hang() {
    let cache = tempfile::tempdir().unwrap();
    // A port nobody listens on: connection refused, retried, then a clear message.
    let dead = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    let url = format!("http://{}", dead.local_addr().unwrap());
    drop(dead);
    let err = fetch::fetch(cache.path(), &Source::HttpMirror(url), "r", &quick_retry()).unwrap_err();
    let msg = format!("{err:#}");
    assert!(msg.contains("failed 3 times") && msg.contains("--mirror"), "{msg}");
}

#[test]
fn a_server_that_accepts_then_stalls_times_out_with_a_hint() {
    let cache = tempfile::tempdir().unwrap();
    let server = common::serve_with(
        common::mirror(),
        common::Serve { max_requests: 10, stall: Some(Duration::from_secs(30)), ..Default::default() },
    );
    let retry =
        Retry { attempts: 2, first_backoff: Duration::from_millis(10), timeout: Duration::from_secs(1) };
    let started = std::time::Instant::now();
    let err = fetch::fetch(cache.path(), &Source::HttpMirror(server.url.clone()), "r", &retry).unwrap_err();
    let msg = format!("{err:#}");
    assert!(started.elapsed() < Duration::from_secs(15), "bounded: took {:?}", started.elapsed());
    assert!(msg.contains("no answer within 1s") && msg.contains("--mirror"), "{msg}");
    assert!(msg.contains(&server.url) && !msg.contains('\n'), "{msg}");
    assert_eq!(server.requests.load(Ordering::SeqCst), 2, "one request per attempt");
}

#[test]
fn a_fetch_killed_midway_leaves_no_trusted_partial_file_and_resumes() {
    let cache = tempfile::tempdir().unwrap();
    let slow = common::serve_with(
        common::mirror(),
        common::Serve { max_requests: 100, delay: Duration::from_millis(150), ..Default::default() },
    );
    let mut child = std::process::Command::new(common::bin())
        .args(["fetch", "--menagerie-ref", "r", "--cache"])
        .arg(cache.path())
        .arg("--mirror")
        .arg(&slow.url)
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    let deadline = std::time::Instant::now() + Duration::from_secs(60);
    while slow.requests.load(Ordering::SeqCst) < 7 && std::time::Instant::now() < deadline {
        std::thread::sleep(Duration::from_millis(5));
    }
    child.kill().unwrap(); // SIGKILL, mid-file or between files
    assert!(!child.wait().unwrap().success());

    // Every file at its real name is whole: the next fetch verifies those and fetches only the rest.
    let model_dir = cache.path().join("r/robotstudio_so101");
    let whole = FILES.iter().filter(|p| model_dir.join(p.path).is_file()).count();
    assert!((5..20).contains(&whole), "{whole} files were in place when the fetch was killed");
    for p in FILES.iter().filter(|p| model_dir.join(p.path).is_file()) {
        assert_eq!(
            course_check::files::sha256_hex(&fs::read(model_dir.join(p.path)).unwrap()),
            p.sha256,
            "{}",
            p.path
        );
    }
    let counting = common::serve(common::mirror(), 0, 100);
    let source = Source::from_mirror(Some(&counting.url)).unwrap();
    let report = fetch::fetch(cache.path(), &source, "r", &quick_retry()).unwrap();
    assert_eq!(report.verified.len(), whole);
    assert_eq!(report.fetched.len(), 20 - whole);
    assert_eq!(counting.requests.load(Ordering::SeqCst), 20 - whole, "only what was missing is fetched");
    let leftovers: Vec<_> = fs::read_dir(model_dir.join("assets"))
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .filter(|n| n.starts_with('.'))
        .collect();
    assert!(leftovers.is_empty(), "partial files left: {leftovers:?}");
}

#[test]
fn a_mirror_without_the_model_is_named() {
    let empty = tempfile::tempdir().unwrap();
    let err = Source::from_mirror(Some(empty.path().to_str().unwrap())).unwrap_err();
    assert!(err.to_string().contains("scene_box.xml"), "{err}");
}

/// The compiled copy kept beside the model: a second load reads it instead of compiling, steps
/// the arm exactly as the XML does, and a damaged copy is compiled again and replaced.
#[test]
fn a_kept_compiled_model_steps_like_the_xml_and_a_damaged_one_is_replaced() {
    use course_check::record::record;
    use std::os::unix::fs::MetadataExt;

    let cache = tempfile::tempdir().unwrap();
    let mirror = common::mirror();
    let load =
        || fetch::fetch_and_load(Some(cache.path()), Some(mirror.to_str().unwrap()), "testref").unwrap();
    let (compiled, report) = load();
    let kept: Vec<_> = fs::read_dir(report.compiled_dir()).unwrap().map(|e| e.unwrap().path()).collect();
    assert_eq!(kept.len(), 1, "{kept:?}");
    let mjb = kept[0].clone();
    assert_eq!(mjb.extension().unwrap(), "mjb");
    let inode = fs::metadata(&mjb).unwrap().ino();

    let (loaded, _) = load();
    assert_eq!(
        fs::metadata(&mjb).unwrap().ino(),
        inode,
        "the second load wrote the file again instead of reading it"
    );
    let xml = course_check::sim::load_scene(&report.scene).unwrap();
    let demos = |m| {
        record(m, 3, 2, 30, &mut |x, y| Ok(course_check::expert::target(x, y)))
            .unwrap()
            .into_iter()
            .map(|e| [e.state, e.action].map(|v| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>()))
            .collect::<Vec<_>>()
    };
    let want = demos(&xml);
    assert_eq!(demos(&compiled), want);
    assert_eq!(demos(&loaded), want, "the kept MJB steps differently from the XML");

    // One flipped byte in the middle: not trusted, compiled again, the file replaced whole.
    let mut bytes = fs::read(&mjb).unwrap();
    let mid = bytes.len() / 2;
    bytes[mid] ^= 0x40;
    fs::write(&mjb, &bytes).unwrap();
    let (repaired, _) = load();
    assert_eq!(demos(&repaired), want);
    let fixed = fs::read(&mjb).unwrap();
    assert_ne!(fixed[mid], bytes[mid], "the damaged copy was left in place");
    assert_eq!(fixed.len(), bytes.len());

    // Other sources (or another MuJoCo) name another file: never the old one's bytes.
    let scene = &report.scene;
    assert_ne!(
        course_check::compiled::path(&report.compiled_dir(), scene, "a"),
        course_check::compiled::path(&report.compiled_dir(), scene, "b")
    );
}
