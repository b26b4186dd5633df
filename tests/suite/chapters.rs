//! A second chapter made of data only (tests/fixtures/chapters/ch0.1_tiny_loop and
//! tests/fixtures/checks/ch0.1.json), dropped into a copy of the course: it is checked,
//! region-locked and rendered with no code for it under src/, and it never disturbs ch5.8.

use crate::common;

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn manifest() -> &'static Path {
    Path::new(env!("CARGO_MANIFEST_DIR"))
}

/// A copy of the course with the fixture chapter added, as an author would add one.
fn course_with_tiny_chapter(to: &Path) {
    for dir in ["src", "chapters", "checks"] {
        common::copy_dir(&manifest().join(dir), &to.join(dir));
    }
    std::fs::copy(manifest().join("course.toml"), to.join("course.toml")).unwrap();
    let fixtures = manifest().join("tests/fixtures");
    common::copy_dir(&fixtures.join("chapters/ch0.1_tiny_loop"), &to.join("chapters/ch0.1_tiny_loop"));
    std::fs::copy(fixtures.join("checks/ch0.1.json"), to.join("checks/ch0.1.json")).unwrap();
}

struct Run {
    code: Option<i32>,
    stdout: String,
    stderr: String,
}

fn course_check(root: &Path, args: &[&str]) -> Run {
    let Output { status, stdout, stderr } = Command::new(common::bin())
        .current_dir(root)
        .env_remove("COURSE_CHECK_ROOT")
        .env("COURSE_CHECK_MIRROR", common::mirror())
        .args(args)
        .output()
        .unwrap();
    Run {
        code: status.code(),
        stdout: String::from_utf8_lossy(&stdout).into_owned(),
        stderr: String::from_utf8_lossy(&stderr).into_owned(),
    }
}

fn edit(path: &Path, from: &str, to: &str) {
    let text = std::fs::read_to_string(path).unwrap();
    assert!(text.contains(from), "{} has no {from:?}", path.display());
    std::fs::write(path, text.replacen(from, to, 1)).unwrap();
}

fn files_under(dir: &Path, out: &mut Vec<PathBuf>) {
    for entry in std::fs::read_dir(dir).unwrap() {
        let path = entry.unwrap().path();
        if path.is_dir() {
            files_under(&path, out);
        } else {
            out.push(path);
        }
    }
}

#[test]
fn nothing_under_src_knows_the_second_chapter() {
    let mut files = Vec::new();
    files_under(&manifest().join("src"), &mut files);
    assert!(files.len() > 20);
    for f in files {
        let text = std::fs::read_to_string(&f).unwrap_or_default();
        for word in ["ch0.1", "tiny_loop", "Tiny Loop", "tiny_settings"] {
            assert!(!text.contains(word), "{} mentions {word}", f.display());
        }
    }
}

#[test]
fn a_data_only_chapter_is_checked_locked_and_rendered() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().join("course");
    course_with_tiny_chapter(&root);
    let cache = dir.path().join("cache");
    let cache = cache.to_str().unwrap();

    // Locked: its lock holds exactly the regions its page shows, from src/ and its own code/.
    let r = course_check(&root, &["regions", "ch0.1", "--write"]);
    assert_eq!(r.code, Some(0), "{}", r.stderr);
    let lock = std::fs::read_to_string(root.join("chapters/ch0.1_tiny_loop/regions.lock")).unwrap();
    let names: Vec<&str> =
        lock.lines().filter(|l| !l.starts_with('#')).map(|l| l.split(' ').next().unwrap()).collect();
    assert_eq!(names, ["expert", "tiny_settings"], "{lock}");
    assert!(lock.contains(" chapters/ch0.1_tiny_loop/code/tiny.rs:"), "{lock}");
    let r = course_check(&root, &["regions"]);
    assert_eq!(r.code, Some(0), "{}", r.stderr);
    assert!(r.stdout.contains("ch0.1: 2 regions") && r.stdout.contains("ch5.8: 8 regions"), "{}", r.stdout);

    // Checked: its own seeds, run settings, claims and named run.
    let r = course_check(&root, &["check", "ch0.1", "--cache", cache]);
    assert_eq!(r.code, Some(0), "{}\n{}", r.stdout, r.stderr);
    assert!(r.stdout.contains("all gating claims held"), "{}", r.stdout);
    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(root.join("out/ch0.1/report.json")).unwrap()).unwrap();
    assert_eq!(report["chapter"], "ch0.1");
    assert_eq!(report["seeds"], serde_json::json!([0, 1]));
    assert_eq!(
        (report["config"]["demos"].as_u64(), report["config"]["epochs"].as_u64()),
        (Some(16), Some(60))
    );
    let claims: Vec<&str> =
        report["claims"].as_array().unwrap().iter().map(|c| c["id"].as_str().unwrap()).collect();
    assert_eq!(claims, ["reaches", "swap-hurts", "loss-blind", "expert-perfect"]);
    let loss_blind = &report["claims"][2];
    assert_eq!(loss_blind["verdict"], "held");
    // The run compared with is stated with its settings, whatever the registry named it.
    assert_eq!(
        loss_blind["threshold"],
        "final training loss bits equal (clean run vs 'swapped' run, which sets break obs_swap)"
    );
    assert!(root.join("out/ch0.1/seed-0-swapped/metrics.json").is_file());
    assert!(!root.join("out/ch0.1/seed-1-swapped").exists(), "a first_seed run ran on seed 1");

    // Its registry times no run alone, so there is no one-run time to record: refused before
    // anything runs (the report said one_run_alone 0 and wallclock.csv's check caught it only
    // at the end, naming the file as if its row were the mistake).
    let wall_csv = std::fs::read(root.join("chapters/ch0.1_tiny_loop/wallclock.csv")).unwrap();
    let r = course_check(
        &root,
        &["check", "ch0.1", "--record-wallclock", "--cache", cache, "--out", "out/timed"],
    );
    assert_eq!(r.code, Some(2), "{}", r.stderr);
    assert_eq!(
        r.stderr.trim_end(),
        "error: --record-wallclock records the run the registry times alone, and checks/ch0.1.json has none: add a run with \"timed_alone\": true and no settings (a repeat of the first seed); nothing run"
    );
    assert!(!root.join("out/timed").exists());
    assert_eq!(std::fs::read(root.join("chapters/ch0.1_tiny_loop/wallclock.csv")).unwrap(), wall_csv);

    // The chapter's id is a command too, and its thresholds are its own: a threshold of the
    // tiny chapter that its tiny clone cannot meet fails it, and only it.
    // (A bound no rate can meet, such as 1.5, is refused with the registry.)
    let planted = r#""claims": [
    { "id": "planted", "statement": "s", "experiment": "e", "test": "min_rate", "threshold": { "rate": "noop", "min": 0.5 }, "gate": true },"#;
    edit(&root.join("checks/ch0.1.json"), "\"claims\": [", planted);
    let r = course_check(&root, &["ch0.1", "--seeds", "0", "--cache", cache, "--out", "out/planted"]);
    assert_eq!(r.code, Some(1), "{}", r.stderr);
    assert!(r.stderr.contains("error: claim 'planted' failed: seed 0: noop 0.000 < 0.5"), "{}", r.stderr);
    // The page states the registry's claims: out/ch0.1 was judged by the one put back here.
    edit(&root.join("checks/ch0.1.json"), planted, "\"claims\": [");

    // Its one exercise, from its own catalog with its own letters.
    let r = course_check(&root, &["exercises", "ch0.1"]);
    assert!(
        r.stdout.contains("0 of 1 exercises done") && r.stdout.contains("--predict <X|Y>"),
        "{}",
        r.stdout
    );
    let r = course_check(&root, &["guess", "--predict", "Y", "--cache", cache]);
    assert_eq!(r.code, Some(1), "{}\n{}", r.stdout, r.stderr);
    assert!(r.stdout.contains("What Y missed"), "{}", r.stdout);
    // The answer was shown: the right letter now is no prediction, and is not counted.
    let r = course_check(&root, &["exercise", "ch0.1", "guess", "--predict", "X", "--cache", cache]);
    assert_eq!(r.code, Some(0), "{}\n{}", r.stdout, r.stderr);
    assert!(r.stdout.contains("Right: you predicted X"), "{}", r.stdout);
    assert!(
        r.stdout.contains("Not counted: an earlier run of guess already showed the answer"),
        "{}",
        r.stdout
    );
    let listed = course_check(&root, &["exercises", "ch0.1"]).stdout;
    assert!(
        listed.contains("0 of 1 exercises done") && listed.contains("answer shown, not counted"),
        "{listed}"
    );
    // Right before any reveal, it counts.
    std::fs::remove_file(root.join("out/exercises/ch0.1/state.json")).unwrap();
    let r = course_check(&root, &["guess", "--predict", "X", "--cache", cache]);
    assert_eq!(r.code, Some(0), "{}\n{}", r.stdout, r.stderr);
    assert!(!r.stdout.contains("Not counted"), "{}", r.stdout);
    assert!(course_check(&root, &["exercises", "ch0.1"]).stdout.contains("1 of 1 exercises done"));
    // Without an id: every chapter's exercises, one table each.
    let r = course_check(&root, &["exercises"]);
    assert!(
        r.stdout.contains("ch0.1 · A Tiny Loop: 1 of 1") && r.stdout.contains("ch5.8 · The Real Loop"),
        "{}",
        r.stdout
    );

    // Rendered: its page, with its title, its regions and its claims.
    let r = course_check(&root, &["page", "ch0.1"]);
    assert_eq!(r.code, Some(0), "{}", r.stderr);
    let html = std::fs::read_to_string(root.join("site/ch0.1.html")).unwrap();
    for needle in ["A Tiny Loop", "region-tiny_settings", "region-expert", "swap-hurts", "loss-blind"] {
        assert!(html.contains(needle), "the page lacks {needle}");
    }
    assert!(!html.contains("region-train"), "the page shows a region its chapter does not include");
    // The loss figure finds the broken run by its settings, whatever the registry named it.
    assert!(html.contains("class=\"loss-line broken\""), "the losses figure lacks the 'swapped' run");
    // Its tiers and its loop's stages are its own data.
    assert!(html.contains("Any CPU") && !html.contains("NVIDIA T4"), "the tier list is not the chapter's");
    assert!(html.contains("16 scripted reaches") && !html.contains("a LeRobotDataset v3.0 on disk"));

    // A report of another experiment is not the page's: other settings, other seeds, or a
    // verdict edited by hand are refused, and the page already there is kept.
    let r = course_check(&root, &["check", "ch0.1", "--epochs", "2", "--cache", cache, "--out", "out/quick"]);
    assert!(matches!(r.code, Some(0 | 1)), "{}", r.stderr);
    let r = course_check(&root, &["page", "ch0.1", "--report", "out/quick"]);
    assert_eq!(r.code, Some(2), "{}", r.stderr);
    assert!(r.stderr.contains("settings other than the chapter's (epochs 2, not 60)"), "{}", r.stderr);
    let edited = root.join("out/edited");
    crate::common::copy_dir(&root.join("out/ch0.1"), &edited);
    let report = edited.join("report.json");
    let text = std::fs::read_to_string(&report).unwrap();
    std::fs::write(&report, text.replacen("\"seeds\": [\n    0,\n    1\n  ]", "\"seeds\": [\n    1\n  ]", 1))
        .unwrap();
    let r = course_check(&root, &["page", "ch0.1", "--report", "out/edited"]);
    assert!(r.stderr.contains("covers seeds [1], not the chapter's [0, 1]"), "{}", r.stderr);
    std::fs::write(&report, text.replacen("\"passed\": true", "\"passed\": false", 1)).unwrap();
    let r = course_check(&root, &["page", "ch0.1", "--report", "out/edited"]);
    assert!(r.stderr.contains("says passed: false while its gating claims say held"), "{}", r.stderr);
    assert_eq!(std::fs::read_to_string(root.join("site/ch0.1.html")).unwrap(), html);

    // A wallclock.csv the page cannot show honestly: a second row of a tier (the last one
    // used to win), a tier the chapter does not list (shown anyway), a date that is not a
    // day, seconds no run takes (1e308 read "307445734561825860 min 15 s"). Each is one
    // line naming the file, the line and the value; the page already there is kept.
    let wall = root.join("chapters/ch0.1_tiny_loop/wallclock.csv");
    let h = "tier,wall_seconds,date,commit,cpu,cores\n";
    let row = "cpu-laptop,3.70,2026-12-15,dff90b7,Xeon,2\n";
    let secs = "is not a number of seconds one run takes (more than 0, under 86400: one day)";
    for (csv, want) in [
        (
            format!("{h}{row}{row}"),
            "3: tier 'cpu-laptop' already has a row (line 2); keep one row per tier".to_string(),
        ),
        (
            format!("{h}{row}tpu,1.0,2026-12-15,c,X,2\n"),
            "3: tier 'tpu' is not one of the chapter's tiers (cpu-laptop)".into(),
        ),
        (
            format!("{h}cpu-laptop,3.70,yesterday,c,X,2\n"),
            "2: date 'yesterday' is not a date like 2026-12-13 (YYYY-MM-DD)".into(),
        ),
        (format!("{h}cpu-laptop,1e308,2026-12-15,c,X,2\n"), format!("2: wall_seconds '1e308' {secs}")),
        (format!("{h}cpu-laptop,NaN,2026-12-15,c,X,2\n"), format!("2: wall_seconds 'NaN' {secs}")),
        (format!("{h}cpu-laptop,-inf,2026-12-15,c,X,2\n"), format!("2: wall_seconds '-inf' {secs}")),
        (format!("{h}cpu-laptop,-1,2026-12-15,c,X,2\n"), format!("2: wall_seconds '-1' {secs}")),
    ] {
        std::fs::write(&wall, &csv).unwrap();
        let r = course_check(&root, &["page", "ch0.1"]);
        assert_eq!(r.code, Some(2), "{csv}: {}", r.stderr);
        assert_eq!(r.stderr.trim_end(), format!("error: chapters/ch0.1_tiny_loop/wallclock.csv:{want}"));
    }
    assert_eq!(std::fs::read_to_string(root.join("site/ch0.1.html")).unwrap(), html);
}

/// The tester's two silent misses in a chapter's own files, through the commands: a
/// directive inside an HTML block (the page printed it as text, `regions` ignored it), and a
/// source folder listed twice or inside another (every region "defined twice" at one line).
#[test]
fn a_directive_in_raw_html_and_overlapping_sources_are_one_line_errors() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().join("course");
    course_with_tiny_chapter(&root);
    let md = root.join("chapters/ch0.1_tiny_loop/chapter.md");
    edit(&md, "{{#region expert}}\n", "<div class=\"note\">\n{{#region expert}}\n</div>\n");
    let want = "chapters/ch0.1_tiny_loop/chapter.md:11: a directive cannot sit inside an HTML block (opened at line 10); \
close the block first: end it (a blank line ends a <div> block) and give the directive its own paragraph";
    let r = course_check(&root, &["regions", "ch0.1"]);
    assert_eq!(r.code, Some(1), "{}", r.stderr);
    assert_eq!(r.stderr.trim_end(), format!("error: ch0.1: {want}"));
    let r = course_check(&root, &["regions", "ch0.1", "--write"]);
    assert_eq!(r.code, Some(1), "{}", r.stderr);
    assert!(!root.join("chapters/ch0.1_tiny_loop/regions.lock").exists(), "no lock written from it");
    let r = course_check(&root, &["page", "ch0.1"]);
    assert_eq!(r.code, Some(2), "{}", r.stderr);
    assert_eq!(r.stderr.trim_end(), format!("error: {want}"));
    // Closed with blank lines, it is a region again.
    edit(
        &md,
        "<div class=\"note\">\n{{#region expert}}\n</div>\n",
        "<div class=\"note\">\n\n{{#region expert}}\n\n</div>\n",
    );
    let r = course_check(&root, &["regions", "ch0.1", "--write"]);
    assert_eq!(r.code, Some(0), "{}", r.stderr);
    assert!(r.stdout.contains("(2 regions"), "{}", r.stdout);

    let toml = root.join("chapters/ch0.1_tiny_loop/chapter.toml");
    let line =
        std::fs::read_to_string(&toml).unwrap().lines().position(|l| l.starts_with("sources = ")).unwrap()
            + 1;
    for (sources, what) in [
        ("[\"src\", \"src\"]", "'src' is listed twice (also as 'src'); list each folder once"),
        ("[\"src\", \"src/page\"]", "'src/page' is inside 'src', which already scans it; drop 'src/page'"),
    ] {
        let text = std::fs::read_to_string(&toml).unwrap();
        let start = text.find("sources = ").unwrap();
        let end = start + text[start..].find('\n').unwrap();
        std::fs::write(&toml, format!("{}sources = {sources}{}", &text[..start], &text[end..])).unwrap();
        let r = course_check(&root, &["regions"]);
        assert_eq!(r.code, Some(2), "{}", r.stderr);
        assert_eq!(
            r.stderr.trim_end(),
            format!("error: chapters/ch0.1_tiny_loop/chapter.toml:{line}: regions.sources: {what}")
        );
        assert!(!r.stderr.contains("defined twice"));
    }
}

#[test]
fn a_region_of_another_chapter_never_fails_this_one() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().join("course");
    course_with_tiny_chapter(&root);
    assert_eq!(course_check(&root, &["regions", "ch0.1", "--write"]).code, Some(0));

    // The tiny chapter's own region changes: its lock is stale, ch5.8's is not.
    edit(&root.join("chapters/ch0.1_tiny_loop/code/tiny.rs"), "epochs: 60", "epochs: 61");
    let tiny = course_check(&root, &["regions", "ch0.1"]);
    assert_eq!(tiny.code, Some(1));
    assert!(
        tiny.stderr.contains("region 'tiny_settings' drifted")
            && tiny.stderr.contains("course-check regions ch0.1 --write && course-check page ch0.1"),
        "{}",
        tiny.stderr
    );
    assert_eq!(course_check(&root, &["regions", "ch5.8"]).code, Some(0));
    assert_eq!(course_check(&root, &["regions", "ch0.1", "--write"]).code, Some(0));

    // Another chapter anchors a line inside ch5.8's `train` region: ch5.8 stays green.
    let train = root.join("src/train.rs");
    let text = std::fs::read_to_string(&train).unwrap();
    let start = text.find("// ANCHOR: train\n").unwrap() + "// ANCHOR: train\n".len();
    let line_end = start + text[start..].find('\n').unwrap() + 1;
    let nested = format!(
        "{}// ANCHOR: lesson_line\n{}// ANCHOR_END: lesson_line\n{}",
        &text[..start],
        &text[start..line_end],
        &text[line_end..]
    );
    std::fs::write(&train, nested).unwrap();
    let r = course_check(&root, &["regions"]);
    assert_eq!(r.code, Some(0), "{}", r.stderr);

    // A line both chapters show changes: each chapter says so, with its own fix.
    edit(&root.join("src/expert.rs"), "// ANCHOR: expert\n", "// ANCHOR: expert\n// a new comment\n");
    let r = course_check(&root, &["regions"]);
    assert_eq!(r.code, Some(1));
    assert!(r.stderr.contains("course-check regions ch0.1 --write"), "{}", r.stderr);
    assert!(r.stderr.contains("course-check regions ch5.8 --write"), "{}", r.stderr);
    assert_eq!(r.stderr.matches("region 'expert' drifted").count(), 2, "{}", r.stderr);
}

#[test]
fn chapter_and_registry_mistakes_are_one_line_errors() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().join("course");
    course_with_tiny_chapter(&root);

    let r = course_check(&root, &["check", "ch9"]);
    assert_eq!(r.code, Some(2));
    assert_eq!(r.stderr.trim(), "error: unknown chapter 'ch9' (chapters here: ch0.1, ch5.8)");
    let r = course_check(&root, &["ch9"]);
    assert!(r.stderr.contains("unrecognized command 'ch9'"), "{}", r.stderr);

    let registry = root.join("checks/ch0.1.json");
    edit(&registry, "\"against\": \"swapped\"", "\"against\": \"swaped\"");
    let r = course_check(&root, &["check", "ch0.1"]);
    assert_eq!(r.code, Some(2));
    assert!(
        r.stderr.contains(
            "claim 'loss-blind' is against run 'swaped', which \"runs\" does not define (runs: swapped)"
        ),
        "{}",
        r.stderr
    );
    assert_eq!(r.stderr.lines().count(), 1, "{}", r.stderr);
    edit(&registry, "\"against\": \"swaped\"", "\"against\": \"swapped\"");

    let toml = root.join("chapters/ch0.1_tiny_loop/chapter.toml");
    edit(&toml, "epochs = 60", "epochs = 60\nepocs = 3");
    let r = course_check(&root, &["check", "ch0.1"]);
    assert_eq!(r.code, Some(2));
    assert!(
        r.stderr
            .starts_with("error: chapters/ch0.1_tiny_loop/chapter.toml:29: [run]: unknown setting 'epocs'"),
        "{}",
        r.stderr
    );
    edit(&toml, "epocs = 3", "");
    edit(&toml, "title = ", "titel = ");
    let r = course_check(&root, &["regions"]);
    assert_eq!(r.code, Some(2));
    assert!(
        r.stderr.starts_with("error: chapters/ch0.1_tiny_loop/chapter.toml:4: unknown field `titel`"),
        "{}",
        r.stderr
    );
    assert_eq!(r.stderr.lines().count(), 1, "{}", r.stderr);
}

/// A report folder changed after its check is not the chapter's check: report.json's figures
/// or a verdict edited, a run's metrics.json edited along with it, a named run's folder
/// replaced by a copy of the clean run's (which "reproduces" it by construction), or claims
/// judged by a registry other than the chapter's own. Before, `page` rendered each of these
/// as the chapter's checked claims; now each is one line, and the page already there is kept.
#[test]
fn a_report_changed_after_its_check_is_not_rendered() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().join("course");
    course_with_tiny_chapter(&root);
    let cache = dir.path().join("cache");
    let cache = cache.to_str().unwrap();
    // A repeat run (no settings), as ch5.8's `deterministic` claim has.
    edit(
        &root.join("checks/ch0.1.json"),
        "\"runs\": {\n",
        "\"runs\": {\n    \"again\": { \"on\": \"first_seed\", \"settings\": {} },\n",
    );
    assert_eq!(course_check(&root, &["regions", "ch0.1", "--write"]).code, Some(0));
    let r = course_check(&root, &["check", "ch0.1", "--cache", cache]);
    assert_eq!(r.code, Some(0), "{}\n{}", r.stdout, r.stderr);
    let r = course_check(&root, &["page", "ch0.1"]);
    assert_eq!(r.code, Some(0), "{}", r.stderr);
    let html = std::fs::read_to_string(root.join("site/ch0.1.html")).unwrap();

    type Json = serde_json::Value;
    let read = |p: &Path| -> Json { serde_json::from_str(&std::fs::read_to_string(p).unwrap()).unwrap() };
    let write = |p: &Path, v: &Json| std::fs::write(p, serde_json::to_string_pretty(v).unwrap()).unwrap();
    let edit_json = |p: &Path, f: &dyn Fn(&mut Json)| {
        let mut v = read(p);
        f(&mut v);
        write(p, &v);
    };
    let edited = root.join("out/edited");
    let refused = |change: &dyn Fn(&Path), needle: &str| {
        let _ = std::fs::remove_dir_all(&edited);
        crate::common::copy_dir(&root.join("out/ch0.1"), &edited);
        change(&edited);
        let r = course_check(&root, &["page", "ch0.1", "--report", "out/edited"]);
        assert_eq!(r.code, Some(2), "expected {needle:?}: {}", r.stderr);
        assert!(r.stderr.contains(needle), "{needle:?} not in: {}", r.stderr);
        assert_eq!(r.stderr.lines().count(), 1, "{}", r.stderr);
        assert_eq!(std::fs::read_to_string(root.join("site/ch0.1.html")).unwrap(), html);
    };
    let flip = |r: f64| if r >= 0.5 { r - 0.5 } else { r + 0.5 };
    // A verdict edited: the non-gating claim shown as held (passed is unchanged).
    refused(
        &|d| {
            let mut rep = read(&d.join("report.json"));
            let c = rep["claims"].as_array_mut().unwrap().iter_mut().find(|c| c["id"] == "expert-perfect");
            let c = c.unwrap();
            c["verdict"] = Json::from(if c["verdict"] == "held" { "not-reproduced" } else { "held" });
            write(&d.join("report.json"), &rep);
        },
        "its claim 'expert-perfect'",
    );
    // A tier the chapter does not list (a merge takes its shards' tier as they say it).
    refused(
        &|d| {
            let mut rep = read(&d.join("report.json"));
            rep["tier"] = Json::from("tpu");
            write(&d.join("report.json"), &rep);
        },
        "it was measured on tier 'tpu', which is not one of the chapter's (cpu-laptop)",
    );
    // A seed's rate edited in report.json only.
    refused(
        &|d| {
            let mut rep = read(&d.join("report.json"));
            let v = rep["per_seed"][1]["clean"]["random"].as_f64().unwrap();
            rep["per_seed"][1]["clean"]["random"] = Json::from(flip(v));
            write(&d.join("report.json"), &rep);
        },
        "its figures for seed 1 are not what its run folders hold",
    );
    // ... and in the run's metrics.json too: its final distances still say what was measured.
    refused(
        &|d| {
            let (rp, mp) = (d.join("report.json"), d.join("seed-1/metrics.json"));
            let (mut rep, mut m) = (read(&rp), read(&mp));
            let v = flip(m["random_success_rate"].as_f64().unwrap());
            m["random_success_rate"] = Json::from(v);
            rep["per_seed"][1]["clean"]["random"] = Json::from(v);
            write(&rp, &rep);
            write(&mp, &m);
        },
        "random_success_rate",
    );
    // The repeat's folder replaced by a copy of the clean run's.
    refused(
        &|d| {
            std::fs::remove_dir_all(d.join("seed-0-again")).unwrap();
            crate::common::copy_dir(&d.join("seed-0"), &d.join("seed-0-again"));
        },
        "a copy of that run's folder",
    );
    // The replay's rollouts.json edited: not the file the check wrote.
    refused(
        &|d| {
            edit_json(&d.join("seed-0/rollouts.json"), &|ro| {
                ro["obs_swap"]["success"] = Json::from(!ro["obs_swap"]["success"].as_bool().unwrap());
            })
        },
        "its seed-0/rollouts.json is not the file its check wrote",
    );
    // ... even where it still ends where the run's metrics say: the box moved and every tip
    // but the last held still (the figures never held the path).
    refused(
        &|d| {
            edit_json(&d.join("seed-0/rollouts.json"), &|ro| {
                ro["box"][0] = Json::from(ro["box"][0].as_f64().unwrap() - 0.1);
                let tip = ro["clone"]["tip"].as_array_mut().unwrap();
                let (first, n) = (tip[0].clone(), tip.len());
                tip[..n - 1].fill(first);
            })
        },
        "its seed-0/rollouts.json is not the file its check wrote",
    );
    // The broken run's loss curve, which the page draws beside the clean one, edited.
    refused(
        &|d| {
            edit_json(&d.join("seed-0-swapped/metrics.json"), &|m| {
                for l in m["epoch_loss"].as_array_mut().unwrap() {
                    *l = Json::from(l.as_f64().unwrap() * 50.0);
                }
            })
        },
        "its seed-0-swapped/metrics.json is not the file its check wrote",
    );
    // Another Menagerie ref than the chapter pins (`check --menagerie-ref ...`).
    refused(
        &|d| edit_json(&d.join("report.json"), &|rep| rep["menagerie_ref"] = Json::from("1111111")),
        "it fetched the model at menagerie ref \"1111111\", not the chapter's",
    );
    // A replay point metres away, with report.json's digest made to match (a forger's
    // edit): one line, not a grid of billions of lines (before: a capacity-overflow panic).
    refused(
        &|d| {
            let ro = d.join("seed-0/rollouts.json");
            edit_json(&ro, &|ro| ro["box"][0] = Json::from(1e19));
            let sha = course_check::files::sha256_hex(&std::fs::read(&ro).unwrap());
            edit_json(&d.join("report.json"), &|rep| {
                rep["per_seed"][0]["files"]["seed-0/rollouts.json"] = Json::from(sha.clone());
            });
        },
        "rollouts.json: a point at [1e19, ",
    );
    // The chapter's registry changed since the check (or the check used `--registry`).
    let registry = root.join("checks/ch0.1.json");
    edit(&registry, "\"clone_min\": 0.8", "\"clone_min\": 0.5");
    refused(
        &|_| {},
        "its claim 'reaches' (held; threshold: clone >= 0.8 and clone - max(no-op, random) >= 0.5, on every \
         seed) is not what checks/ch0.1.json decides from its figures (held; threshold: clone >= 0.5",
    );
    edit(&registry, "\"clone_min\": 0.5", "\"clone_min\": 0.8");
    // Only a statement reworded: both sides read the same, so the line names the field.
    edit(&registry, "Even at tiny settings", "At tiny settings");
    refused(&|_| {}, "judged by another registry (they differ in: statement)");
    edit(&registry, "At tiny settings", "Even at tiny settings");
    // The report as its check wrote it renders.
    let r = course_check(&root, &["page", "ch0.1", "--report", "out/ch0.1"]);
    assert_eq!(r.code, Some(0), "{}", r.stderr);
}

/// `merge` over code that drifted from its lock exited 0, "all gating claims held", where
/// `check` and `page` stop: a single machine's check never gives that green.
#[test]
fn merge_stops_on_drifted_code_as_check_does() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().join("course");
    course_with_tiny_chapter(&root);
    let cache = dir.path().join("cache");
    let cache = cache.to_str().unwrap();
    assert_eq!(course_check(&root, &["regions", "ch0.1", "--write"]).code, Some(0));
    let r = course_check(&root, &["check", "ch0.1", "--shard", "1/1", "--out", "out/s1", "--cache", cache]);
    assert_eq!(r.code, Some(0), "{}\n{}", r.stdout, r.stderr);
    let r = course_check(&root, &["merge", "out/s1", "--out", "out/m1"]);
    assert_eq!(r.code, Some(0), "{}\n{}", r.stdout, r.stderr);
    // A shard naming a chapter the course lacks names the shard.json that says so.
    crate::common::copy_dir(&root.join("out/s1"), &root.join("out/s9"));
    edit(&root.join("out/s9/shard.json"), "\"chapter\": \"ch0.1\"", "\"chapter\": \"ch9.9\"");
    let r = course_check(&root, &["merge", "out/s9", "--out", "out/m9"]);
    assert_eq!(r.code, Some(2), "{}", r.stderr);
    assert!(r.stderr.starts_with("error: out/s9/shard.json names chapter 'ch9.9': "), "{}", r.stderr);
    edit(&root.join("chapters/ch0.1_tiny_loop/code/tiny.rs"), "epochs: 60", "epochs: 61");
    let r = course_check(&root, &["merge", "out/s1", "--out", "out/m2"]);
    assert_eq!(r.code, Some(1), "{}\n{}", r.stdout, r.stderr);
    assert!(
        r.stderr.contains(
            "error: merge ch0.1 stopped: the code its page shows is not the code its regions.lock fingerprints"
        ),
        "{}",
        r.stderr
    );
    assert!(!root.join("out/m2").exists());
}
