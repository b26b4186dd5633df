//! Region scanning, the lock, and drift detection.

use crate::pagekit;

use std::path::{Path, PathBuf};

/// The regions a chapter.md shows, read as `course-check regions` reads them.
fn page_refs(md: &str) -> Vec<String> {
    course_check::page::region_refs(md, PAGE).unwrap()
}

use course_check::regions::{
    self, Lock, Problem, check_page, fingerprint, read_lock, scan, scan_source, shown, write_lock,
};

const PAGE: &str = "chapters/ch1_x/chapter.md";
const FIX: &str = "course-check regions ch1 --write && course-check page ch1";

/// A throwaway project: `src/` with the given files, and the lock path next to the chapter.
struct Project {
    dir: tempfile::TempDir,
}

impl Project {
    fn new(files: &[(&str, &str)]) -> Project {
        let dir = tempfile::tempdir().unwrap();
        let p = Project { dir };
        for (path, text) in files {
            p.write(path, text);
        }
        p
    }

    fn root(&self) -> &Path {
        self.dir.path()
    }

    fn write(&self, path: &str, text: &str) {
        let full = self.root().join(path);
        std::fs::create_dir_all(full.parent().unwrap()).unwrap();
        std::fs::write(full, text).unwrap();
    }

    fn edit(&self, path: &str, from: &str, to: &str) {
        let full = self.root().join(path);
        let text = std::fs::read_to_string(&full).unwrap();
        assert!(text.contains(from), "{path} has no {from:?}");
        std::fs::write(full, text.replacen(from, to, 1)).unwrap();
    }

    fn scan(&self) -> anyhow::Result<Vec<regions::Region>> {
        scan(&self.root().join("src"), self.root())
    }

    fn lock_path(&self) -> PathBuf {
        self.root().join("chapters/ch1_x/regions.lock")
    }

    fn check(&self, refs: &[&str]) -> Result<(), Vec<Problem>> {
        let regions = self.scan().unwrap();
        let lock = read_lock(&self.lock_path(), FIX).unwrap();
        let refs: Vec<String> = refs.iter().map(|s| s.to_string()).collect();
        check_page(&regions, &lock, &refs, PAGE, FIX)
    }

    /// The lock of a page that shows every region there is.
    fn write_lock(&self) {
        write_lock(&self.lock_path(), "ch1", &self.scan().unwrap()).unwrap();
    }

    /// The lock of a page that shows only `refs`.
    fn write_lock_for(&self, refs: &[&str]) {
        let refs: Vec<String> = refs.iter().map(|s| s.to_string()).collect();
        write_lock(&self.lock_path(), "ch1", &shown(&self.scan().unwrap(), &refs)).unwrap();
    }
}

const TRAIN: &str = "\
use std::fmt;

// ANCHOR: train
fn train() {
    let lr = 1e-3;
}
// ANCHOR_END: train

fn helper() {}
";

const EVAL: &str = "\
    // ANCHOR: deploy
    fn deploy() {}
    // ANCHOR_END: deploy
";

fn messages(problems: &[Problem]) -> Vec<String> {
    problems.iter().map(ToString::to_string).collect()
}

#[test]
fn scan_finds_exact_bytes_lines_and_fingerprint() {
    let p = Project::new(&[("src/train.rs", TRAIN), ("src/nested/eval.rs", EVAL)]);
    let found = p.scan().unwrap();
    assert_eq!(found.len(), 2);
    // Sorted file order: src/nested/eval.rs before src/train.rs.
    let (deploy, train) = (&found[0], &found[1]);
    assert_eq!(deploy.name, "deploy");
    assert_eq!(deploy.file, PathBuf::from("src/nested/eval.rs"));
    assert_eq!((deploy.start_line, deploy.end_line), (2, 2));
    assert_eq!(deploy.text, "    fn deploy() {}\n");
    assert_eq!(train.file, PathBuf::from("src/train.rs"));
    assert_eq!((train.start_line, train.end_line), (4, 6));
    assert_eq!(train.text, "fn train() {\n    let lr = 1e-3;\n}\n");
    assert_eq!(train.location(), "src/train.rs:4-6");
    assert_eq!(train.sha256, fingerprint(&train.text));
    // A known vector, so the fingerprint is plain sha256 of the bytes and nothing else.
    assert_eq!(fingerprint("hello\n"), "5891b5b522d5df086d0ff0b110fbd9d21bb4fc7163af34d08286a2e846f6be03");
}

#[test]
fn crlf_bytes_are_kept_and_doc_comments_are_not_markers() {
    let src =
        "/// ANCHOR: not-a-marker\n//! ANCHOR_END: nope\r\n// ANCHOR: a\r\nx();\r\n// ANCHOR_END: a\r\n";
    let found = scan_source(Path::new("src/x.rs"), src).unwrap();
    assert_eq!(found.len(), 1);
    assert_eq!(found[0].text, "x();\r\n");
}

#[test]
fn editing_inside_a_region_is_drift_until_the_lock_is_rewritten() {
    let p = Project::new(&[("src/train.rs", TRAIN)]);
    p.write_lock();
    p.check(&["train"]).unwrap();
    let before = p.scan().unwrap()[0].sha256.clone();

    p.edit("src/train.rs", "let lr = 1e-3;", "let lr = 3e-4;");
    let after = p.scan().unwrap()[0].sha256.clone();
    let problems = p.check(&["train"]).unwrap_err();
    assert_eq!(
        messages(&problems),
        [format!(
            "region 'train' drifted: src/train.rs:4-6 fingerprint was {}..., now {}...; \
re-render with: course-check regions ch1 --write && course-check page ch1",
            &before[..12],
            &after[..12]
        )]
    );
    assert!(matches!(&problems[0], Problem::Drifted { name, .. } if name == "train"));

    p.write_lock();
    p.check(&["train"]).unwrap();
    // The same file with CRLF line endings (a Windows checkout): drift, and the line says why.
    let text = std::fs::read_to_string(p.root().join("src/train.rs")).unwrap();
    std::fs::write(p.root().join("src/train.rs"), text.replace('\n', "\r\n")).unwrap();
    let said = messages(&p.check(&["train"]).unwrap_err()).join("\n");
    assert!(said.contains("(its lines end in CRLF: a checkout that converts line endings"), "{said}");
}

#[test]
fn code_outside_regions_and_moved_regions_are_not_drift() {
    let p = Project::new(&[("src/train.rs", TRAIN)]);
    p.write_lock();
    p.edit("src/train.rs", "fn helper() {}", "fn helper() { println!(\"changed\"); }");
    p.check(&["train"]).unwrap();
    // Same bytes, new line numbers: the region moved, it did not change.
    p.edit("src/train.rs", "use std::fmt;\n", "use std::fmt;\n\n\n// more code above\n");
    assert_eq!(p.scan().unwrap()[0].start_line, 7);
    p.check(&["train"]).unwrap();
}

/// Editors' files are not sources: the build leaves them out, so a region in one never ran.
/// Before, `src/.shadow.rs` defined a region the page showed as the chapter's code.
#[test]
fn regions_in_editors_files_are_not_regions() {
    let p = Project::new(&[
        ("src/train.rs", TRAIN),
        ("src/.shadow.rs", EVAL),
        ("src/train.rs~", &TRAIN.replace("train", "backup")),
        ("src/.hidden/eval.rs", &EVAL.replace("deploy", "hidden")),
    ]);
    let names: Vec<String> = p.scan().unwrap().into_iter().map(|r| r.name).collect();
    assert_eq!(names, ["train"]);
    p.write("src/eval.rs", EVAL);
    let names: Vec<String> = p.scan().unwrap().into_iter().map(|r| r.name).collect();
    assert_eq!(names, ["deploy", "train"]);
}

#[test]
fn page_reference_to_an_unknown_region_is_reported() {
    let p = Project::new(&[("src/train.rs", TRAIN)]);
    p.write_lock();
    let problems = p.check(&["train", "foo"]).unwrap_err();
    assert_eq!(
        messages(&problems),
        ["region 'foo' is referenced by chapters/ch1_x/chapter.md but no source file defines it"]
    );
    let custom =
        check_page(&p.scan().unwrap(), &Lock::default(), &["zzz".into()], "other.md", FIX).unwrap_err();
    assert!(messages(&custom).iter().any(|m| m.contains("referenced by other.md")));
}

#[test]
fn removed_and_new_regions_are_reported() {
    let p = Project::new(&[("src/train.rs", TRAIN)]);
    p.write_lock();
    p.write("src/eval.rs", EVAL);
    // The page starts showing a region the lock has not seen.
    let problems = p.check(&["train", "deploy"]).unwrap_err();
    assert_eq!(
        messages(&problems),
        ["region 'deploy' (src/eval.rs:2-2) is shown by the page but not in the lock; \
re-render with: course-check regions ch1 --write && course-check page ch1"]
    );
    p.write_lock_for(&["train", "deploy"]);
    std::fs::remove_file(p.root().join("src/train.rs")).unwrap();
    let problems = p.check(&["deploy"]).unwrap_err();
    assert_eq!(
        messages(&problems),
        ["region 'train' is in the lock but the page no longer shows it or the sources no longer have it \
(it was at src/train.rs:4-6); re-render with: course-check regions ch1 --write && course-check page ch1"]
    );
}

#[test]
fn regions_the_page_does_not_show_are_another_chapters_business() {
    let p = Project::new(&[("src/train.rs", TRAIN)]);
    p.write_lock_for(&["train"]);
    // Another chapter anchors and then edits code this page never shows.
    p.write("src/eval.rs", EVAL);
    p.check(&["train"]).unwrap();
    p.edit("src/eval.rs", "fn deploy() {}", "fn deploy() { changed(); }");
    p.check(&["train"]).unwrap();
    // It even nests its anchors inside this page's region: the marker lines are not bytes of
    // `train`, so its fingerprint does not move.
    let before = p.scan().unwrap().into_iter().find(|r| r.name == "train").unwrap().sha256;
    p.edit(
        "src/train.rs",
        "    let lr = 1e-3;\n",
        "    // ANCHOR: lr\n    let lr = 1e-3;\n    // ANCHOR_END: lr\n",
    );
    let found = p.scan().unwrap();
    let train = found.iter().find(|r| r.name == "train").unwrap();
    assert_eq!(train.sha256, before);
    assert_eq!(train.text, "fn train() {\n    let lr = 1e-3;\n}\n");
    p.check(&["train"]).unwrap();
    // But editing the shared line is drift for both pages.
    p.edit("src/train.rs", "let lr = 1e-3;", "let lr = 3e-4;");
    assert!(
        matches!(&p.check(&["train"]).unwrap_err()[..], [Problem::Drifted { name, .. }] if name == "train")
    );
}

fn scan_error(files: &[(&str, &str)]) -> String {
    Project::new(files).scan().unwrap_err().to_string()
}

#[test]
fn unclosed_region() {
    let e = scan_error(&[("src/a.rs", "x\n// ANCHOR: fetch\nfn f() {}\n")]);
    assert_eq!(e, "src/a.rs:2: region 'fetch' is never closed (no ANCHOR_END: fetch after this line)");
}

#[test]
fn end_without_start() {
    let e = scan_error(&[("src/a.rs", "fn f() {}\n// ANCHOR_END: fetch\n")]);
    assert_eq!(e, "src/a.rs:2: ANCHOR_END: fetch has no matching ANCHOR: fetch above it");
}

#[test]
fn duplicated_name_names_both_places() {
    let body = "// ANCHOR: env\nx\n// ANCHOR_END: env\n";
    let e = scan_error(&[("src/a.rs", body), ("src/b.rs", &format!("\n{body}"))]);
    assert_eq!(e, "src/b.rs:2: region 'env' is defined twice: here and at src/a.rs:1");
    let same_file = scan_error(&[("src/a.rs", &format!("{body}{body}"))]);
    assert_eq!(same_file, "src/a.rs:4: region 'env' is defined twice: here and at src/a.rs:1");
}

#[test]
fn nested_same_name() {
    let e = scan_error(&[(
        "src/a.rs",
        "// ANCHOR: env\n// ANCHOR: env\nx\n// ANCHOR_END: env\n// ANCHOR_END: env\n",
    )]);
    assert!(
        e.starts_with("src/a.rs:2: region 'env' is opened again inside itself (first opened at src/a.rs:1)"),
        "{e}"
    );
}

#[test]
fn nested_different_names_are_fine() {
    let src = "// ANCHOR: outer\na\n// ANCHOR: inner\nb\n// ANCHOR_END: inner\n// ANCHOR_END: outer\n";
    let found = scan_source(Path::new("src/a.rs"), src).unwrap();
    let names: Vec<&str> = found.iter().map(|r| r.name.as_str()).collect();
    assert_eq!(names, ["outer", "inner"]);
    assert_eq!(found[1].text, "b\n");
}

#[test]
fn invalid_name() {
    let e = scan_error(&[("src/a.rs", "// ANCHOR: Fetch Model\nx\n// ANCHOR_END: Fetch Model\n")]);
    assert_eq!(
        e,
        "src/a.rs:1: invalid region name 'Fetch Model' (use a-z, 0-9, '_' and '-')\n\
src/a.rs:3: invalid region name 'Fetch Model' (use a-z, 0-9, '_' and '-')"
    );
}

#[test]
fn malformed_and_empty_markers() {
    let e = scan_error(&[("src/a.rs", "// ANCHOR fetch\n")]);
    assert_eq!(e, "src/a.rs:1: malformed region marker; write `// ANCHOR: name` or `// ANCHOR_END: name`");
    let e = scan_error(&[("src/a.rs", "// ANCHOR: e\n// ANCHOR_END: e\n")]);
    assert_eq!(e, "src/a.rs:2: region 'e' is empty (nothing between src/a.rs:1 and here)");
    // Prose that merely starts with the word is not a marker.
    Project::new(&[("src/a.rs", "// ANCHORS are explained in the chapter\n")]).scan().unwrap();
}

#[test]
fn all_errors_of_all_files_are_reported_one_per_line() {
    let e = scan_error(&[("src/a.rs", "// ANCHOR: a\n"), ("src/b.rs", "// ANCHOR_END: b\n")]);
    assert_eq!(e.lines().count(), 2, "{e}");
    assert!(e.lines().next().unwrap().starts_with("src/a.rs:1:"));
    assert!(e.lines().nth(1).unwrap().starts_with("src/b.rs:1:"));
}

#[test]
fn lock_is_sorted_diff_friendly_text_and_round_trips() {
    let p = Project::new(&[("src/train.rs", TRAIN), ("src/eval.rs", EVAL)]);
    p.write_lock();
    let text = std::fs::read_to_string(p.lock_path()).unwrap();
    let entries: Vec<&str> = text.lines().filter(|l| !l.starts_with('#')).collect();
    assert_eq!(entries.len(), 2);
    assert!(entries[0].starts_with("deploy ") && entries[0].ends_with(" src/eval.rs:2-2"), "{text}");
    assert!(entries[1].starts_with("train ") && entries[1].ends_with(" src/train.rs:4-6"), "{text}");
    assert!(text.contains("course-check regions ch1 --write"));
    let lock = read_lock(&p.lock_path(), FIX).unwrap();
    assert_eq!(lock, Lock::from_regions(&p.scan().unwrap()));
    assert_eq!(lock.render("ch1"), text);
}

#[test]
fn malformed_lock_names_file_and_line() {
    let sha = "a".repeat(64);
    let bad = |body: &str| Lock::parse(body, "regions.lock").unwrap_err().to_string();
    assert_eq!(
        bad("# header\ntrain abc\n"),
        "regions.lock:2: expected `name sha256 file:start-end`, found 2 field(s): train abc"
    );
    assert_eq!(
        bad("train xyz src/a.rs:1-2\n"),
        "regions.lock:1: 'xyz' is not a lowercase hex sha256 (64 characters)"
    );
    assert_eq!(
        bad(&format!("train {sha} src/a.rs\n")),
        "regions.lock:1: 'src/a.rs' is not a location like src/x.rs:10-20"
    );
    assert_eq!(
        bad(&format!("train {sha} src/a.rs:5-2\n")),
        "regions.lock:1: 'src/a.rs:5-2' is not a location like src/x.rs:10-20"
    );
    assert_eq!(
        bad(&format!("Train {sha} src/a.rs:1-2\n")),
        "regions.lock:1: invalid region name 'Train' (use a-z, 0-9, '_' and '-')"
    );
    assert_eq!(
        bad(&format!("a {sha} src/a.rs:1-2\n\na {sha} src/b.rs:1-2\n")),
        "regions.lock:3: region 'a' is listed twice (also at line 1)"
    );
    let missing =
        read_lock(Path::new("/nonexistent/regions.lock"), "course-check regions ch1 --write").unwrap_err();
    assert!(format!("{missing:#}").contains("(create it with: course-check regions ch1 --write)"));
    // A lock that is there but not text is not told to be created.
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("regions.lock");
    std::fs::write(&path, b"\xff\xfe").unwrap();
    let e =
        format!("{:#}", course_check::regions::read_lock_shown(&path, "ch/regions.lock", FIX).unwrap_err());
    assert!(
        e.starts_with("cannot read ch/regions.lock (regenerate it with: ") && !e.contains("create"),
        "{e}"
    );
}

#[test]
fn page_refs_follow_the_renderer() {
    let md = "# T\n\n{{#region fetch}}\n\nText `{{#region in-code-span}}`.\n\n```sh\n{{#region in-fence}}\n```\n\n\
{{#claim direction}}\n\n  {{#region env}}  \n";
    assert_eq!(page_refs(md), ["fetch", "env"]);
    // What the page refuses, the lock's reader refuses too, with the page's own message:
    // nothing is locked that the page would not show, or shown that is not locked.
    for bad in [
        format!("{md}\n{{{{#region fetch}}}}\n"),
        format!("{md}\n<div>\n{{{{#region train}}}}\n</div>\n"),
        format!("{md}\nProse\n{{{{#region train}}}}\n"),
        format!("{md}\n{{{{#region Train}}}}\n"),
    ] {
        let e = course_check::page::region_refs(&bad, PAGE).unwrap_err().to_string();
        let page = pagekit::render_with(
            &bad,
            &pagekit::fixture_regions(),
            &pagekit::report(),
            &pagekit::rollouts(),
            &pagekit::wallclock(),
        )
        .unwrap_err()
        .to_string();
        assert_eq!(e.replace(PAGE, pagekit::CHAPTER_PATH), page, "{bad:?}");
        assert!(e.starts_with(&format!("{PAGE}:1")) && !e.contains('\n'), "{e}");
    }
}

/// A chapter that lists one folder twice, or a folder and one inside it, used to scan those
/// files twice and report every region in them as "defined twice" at one and the same line.
#[test]
fn overlapping_source_folders_are_refused_not_scanned_twice() {
    let p = Project::new(&[
        ("src/train.rs", TRAIN),
        ("src/page/eval.rs", "// ANCHOR: page_eval\nx\n// ANCHOR_END: page_eval\n"),
    ]);
    let many = |sources: &[&str]| {
        let sources: Vec<PathBuf> = sources.iter().map(PathBuf::from).collect();
        regions::scan_many(p.root(), &sources)
    };
    assert_eq!(many(&["src"]).unwrap().len(), 2);
    for (sources, want) in [
        (
            &["src", "src"][..],
            "regions.sources: 'src' is listed twice (also as 'src'); list each folder once",
        ),
        (
            &["src", "src/page"],
            "regions.sources: 'src/page' is inside 'src', which already scans it; drop 'src/page'",
        ),
        (
            &["src/page", "./src"],
            "regions.sources: './src' holds 'src/page', listed before it, so its files would be scanned twice; drop 'src/page'",
        ),
    ] {
        let e = many(sources).unwrap_err().to_string();
        assert_eq!(e, want);
        assert!(!e.contains("defined twice"));
    }
    // Two folders that do not overlap are scanned once each.
    let p2 = Project::new(&[("src/train.rs", TRAIN), ("code/x.rs", "// ANCHOR: x\nx\n// ANCHOR_END: x\n")]);
    let found = regions::scan_many(p2.root(), &[PathBuf::from("src"), PathBuf::from("code")]).unwrap();
    assert_eq!(found.iter().filter(|r| r.name == "x").count(), 1);
}

#[test]
fn the_chapter_uses_the_eight_real_regions() {
    assert_eq!(
        page_refs(&pagekit::chapter()),
        ["fetch", "env", "expert", "record", "model", "train", "deploy", "report"]
    );
}

#[test]
fn fixture_sources_match_their_lock() {
    // The fixtures carry a lock like a real project would; it must agree with them.
    let fx = pagekit::fixtures();
    let found = scan(&fx.join("src"), &fx).unwrap();
    let refs = page_refs(&pagekit::chapter());
    if std::env::var_os("UPDATE_FIXTURE_LOCK").is_some() {
        write_lock(&fx.join("regions.lock"), "ch5.8", &shown(&found, &refs)).unwrap();
    }
    let lock = read_lock(&fx.join("regions.lock"), FIX).unwrap();
    check_page(&found, &lock, &refs, PAGE, FIX).unwrap();
}
