//! A chapter is a folder of data: `chapters/<id>_<slug>/chapter.toml` says what it is (id,
//! title, the model it fetches, its seeds, tiers and loop stages, its run settings), and beside
//! it live `chapter.md`, `regions.lock`, `wallclock.csv`, `exercises/` and `solutions/`. Its
//! claims are `checks/<id>.json`. Nothing in the code is keyed by a chapter's id.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use serde::Deserialize;

use crate::config::{Device, RunConfig};

/// One hardware tier of the wall-clock table.
#[derive(Clone, Debug, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct Tier {
    pub id: String,
    pub label: String,
    /// Where this tier's runs train (a GPU tier's row must be its GPU's time).
    #[serde(default)]
    pub device: Device,
}

/// One stage of the page's loop figure, linked to the region that implements it.
#[derive(Clone, Debug, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct LoopStage {
    pub name: String,
    pub what: String,
    pub region: String,
}

#[derive(Clone, Debug, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct ModelRef {
    /// The MuJoCo Menagerie folder, e.g. `robotstudio_so101`.
    pub name: String,
    /// The Menagerie commit it is pinned at.
    pub menagerie_ref: String,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct LoopSpec {
    fps: u32,
    stages: Vec<LoopStage>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RegionSpec {
    /// Spanned, so a bad entry is named with its line.
    sources: Vec<toml::Spanned<PathBuf>>,
}

/// `chapter.toml` as written.
#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct Spec {
    id: String,
    title: String,
    seeds: Vec<u64>,
    model: ModelRef,
    #[serde(rename = "loop")]
    loop_: LoopSpec,
    regions: RegionSpec,
    tiers: Vec<Tier>,
    /// Spanned keys, so a bad setting is named with its line.
    #[serde(default)]
    run: std::collections::BTreeMap<toml::Spanned<String>, serde_json::Value>,
}

/// A chapter, loaded and validated.
#[derive(Clone, Debug)]
pub struct Chapter {
    pub id: String,
    pub title: String,
    /// The course root the chapter belongs to.
    pub root: PathBuf,
    /// `<root>/chapters/<id>_<slug>`.
    pub dir: PathBuf,
    pub seeds: Vec<u64>,
    pub model: ModelRef,
    pub fps: u32,
    pub stages: Vec<LoopStage>,
    /// Folders, relative to the root, whose regions the page may show.
    pub sources: Vec<PathBuf>,
    pub tiers: Vec<Tier>,
    /// RunConfig's defaults with the chapter's `[run]` settings applied.
    pub run: RunConfig,
}

pub const FILE: &str = "chapter.toml";

impl Chapter {
    /// Reads `<dir>/chapter.toml`; every error names the file.
    pub fn load(root: &Path, dir: &Path) -> Result<Chapter> {
        let path = dir.join(FILE);
        let origin = crate::root::show(root, &path);
        let text = std::fs::read_to_string(&path).with_context(|| format!("cannot read {origin}"))?;
        Chapter::parse(root, dir, &text, &origin)
    }

    /// Parses chapter.toml text; `origin` names it in errors.
    pub fn parse(root: &Path, dir: &Path, text: &str, origin: &str) -> Result<Chapter> {
        let spec: Spec = toml::from_str(text).map_err(|e| toml_error(&e, text, origin))?;
        if !valid_id(&spec.id) {
            bail!("{origin}: id '{}' is not a chapter id like ch5.8 (letters, digits, '.', '-')", spec.id);
        }
        let folder = dir.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
        if folder != spec.id && !folder.starts_with(&format!("{}_", spec.id)) {
            bail!(
                "{origin}: id '{}' does not match its folder '{folder}' (name it {}_<slug>)",
                spec.id,
                spec.id
            );
        }
        if spec.seeds.is_empty() {
            bail!("{origin}: seeds is empty; list at least one seed");
        }
        if let Some((i, s)) = spec.seeds.iter().enumerate().find(|(i, s)| spec.seeds[..*i].contains(s)) {
            bail!("{origin}: seeds lists seed {s} twice (entry {}); list each seed once", i + 1);
        }
        if spec.loop_.fps != crate::config::FPS {
            bail!(
                "{origin}: loop.fps = {} but this checker's environment runs at {} frames per second",
                spec.loop_.fps,
                crate::config::FPS
            );
        }
        if spec.model.name != crate::fetch::MODEL_DIR {
            bail!(
                "{origin}: model '{}' is not one this checker pins (it pins {})",
                spec.model.name,
                crate::fetch::MODEL_DIR
            );
        }
        for s in &spec.loop_.stages {
            if !crate::regions::valid_name(&s.region) {
                bail!(
                    "{origin}: loop stage '{}' links to '{}', which is not a region name",
                    s.name,
                    s.region
                );
            }
        }
        // Every stage shows a region: with no folder to find them in, each would fail alone.
        if spec.regions.sources.is_empty() && !spec.loop_.stages.is_empty() {
            bail!(
                "{origin}: regions.sources is empty, but the loop's stages show regions ({}); list the folders \
                 that hold their code, e.g. sources = [\"src\"]",
                spec.loop_.stages.iter().map(|s| s.region.as_str()).collect::<Vec<_>>().join(", ")
            );
        }
        let line_at = |at: usize| text[..at.min(text.len())].matches('\n').count() + 1;
        let line_of = |s: &toml::Spanned<PathBuf>| line_at(s.span().start);
        if let Some(s) =
            spec.regions.sources.iter().find(|s| {
                s.get_ref().is_absolute() || s.get_ref().components().any(|c| c.as_os_str() == "..")
            })
        {
            bail!(
                "{origin}:{}: regions.sources are folders inside the course root (no absolute paths, no '..')",
                line_of(s)
            );
        }
        let sources: Vec<PathBuf> = spec.regions.sources.iter().map(|s| s.get_ref().clone()).collect();
        if let Some(overlap) = crate::regions::overlapping_sources(&sources) {
            bail!(
                "{origin}:{}: regions.sources: {}",
                line_of(&spec.regions.sources[overlap.entry]),
                overlap.message()
            );
        }
        if spec.tiers.is_empty() {
            bail!("{origin}: tiers is empty; list at least one hardware tier");
        }
        if let Some((i, t)) =
            spec.tiers.iter().enumerate().find(|(i, t)| spec.tiers[..*i].iter().any(|u| u.id == t.id))
        {
            bail!(
                "{origin}: tiers: id '{}' is listed twice (tier {}); give each tier its own id",
                t.id,
                i + 1
            );
        }
        // In a real course (not a text parsed on its own), each source folder must be there:
        // a missing one was an error naming no file ("listing sources in ...").
        let course = root.join(crate::root::MARKER).is_file();
        if let Some(s) = spec.regions.sources.iter().find(|s| course && !root.join(s.get_ref()).is_dir()) {
            bail!(
                "{origin}:{}: regions.sources: '{}' is not a folder of the course",
                line_of(s),
                s.get_ref().display()
            );
        }
        // One setting at a time, so a mistake is named with its line.
        let mut run = RunConfig::DEFAULT;
        for (key, value) in &spec.run {
            let at = format!("{origin}:{}: [run]", line_at(key.span().start));
            // Where a run trains is the hardware's, so each tier names its device.
            if key.get_ref() == "device" {
                bail!("{at}: device is a hardware tier's; give it as `device` in that [[tiers]] entry");
            }
            let one = serde_json::Map::from_iter([(key.get_ref().clone(), value.clone())]);
            run = run.with_overrides(&one).with_context(|| at.clone())?;
            // The chapter's runs are its clean loop; a break is a named run of the registry's.
            if run.break_.is_some() {
                bail!(
                    "{at}: break would break every clean run; name it in a run of checks/{}.json instead",
                    spec.id
                );
            }
        }
        Ok(Chapter {
            id: spec.id,
            title: spec.title,
            root: root.to_path_buf(),
            dir: dir.to_path_buf(),
            seeds: spec.seeds,
            model: spec.model,
            fps: spec.loop_.fps,
            stages: spec.loop_.stages,
            sources,
            tiers: spec.tiers,
            run,
        })
    }

    pub fn md_path(&self) -> PathBuf {
        self.dir.join("chapter.md")
    }
    pub fn lock_path(&self) -> PathBuf {
        self.dir.join("regions.lock")
    }
    pub fn wallclock_path(&self) -> PathBuf {
        self.dir.join("wallclock.csv")
    }
    pub fn exercises_dir(&self) -> PathBuf {
        self.dir.join("exercises")
    }
    pub fn solutions_dir(&self) -> PathBuf {
        self.dir.join("solutions")
    }
    /// `checks/<id>.json`.
    pub fn registry_path(&self) -> PathBuf {
        self.root.join("checks").join(format!("{}.json", self.id))
    }
    /// Whether `path` is this chapter's registry, however it is spelt (`--registry
    /// checks/ch5.8.json` from the root is the chapter's own).
    pub fn is_own_registry(&self, path: &Path) -> bool {
        let own = self.registry_path();
        crate::files::same_file(path, &own) || path == own
    }
    /// Where `check <id>` writes report.json and its runs by default.
    pub fn report_dir(&self) -> PathBuf {
        self.root.join("out").join(&self.id)
    }
    /// The page's file name in the site folder.
    pub fn page_file(&self) -> String {
        format!("{}.html", self.id)
    }
    /// A path as messages show it: relative to the course root when inside it.
    pub fn show(&self, path: &Path) -> String {
        crate::root::show(&self.root, path)
    }
    pub fn tier_ids(&self) -> Vec<&str> {
        self.tiers.iter().map(|t| t.id.as_str()).collect()
    }

    /// The settings of the chapter's own check on `tier`: its `[run]`, from seed 0 (the
    /// check's seeds are its `seeds`), training on the tier's device.
    pub fn check_settings(&self, tier: &str) -> RunConfig {
        RunConfig { seed: 0, device: self.tier_device(tier), ..self.run.clone() }
    }

    /// The device a tier trains on (the CPU for a tier the chapter does not list).
    pub fn tier_device(&self, tier: &str) -> Device {
        self.tiers.iter().find(|t| t.id == tier).map_or(Device::Cpu, |t| t.device)
    }
}

/// One line, `file:LINE: message`: toml's own Display spans several lines with a caret.
fn toml_error(e: &toml::de::Error, text: &str, origin: &str) -> anyhow::Error {
    let msg = e.message().trim_end().replace('\n', " ");
    match e.span() {
        Some(span) => {
            let line = text[..span.start.min(text.len())].matches('\n').count() + 1;
            anyhow::anyhow!("{origin}:{line}: {msg}")
        }
        None => anyhow::anyhow!("{origin}: {msg}"),
    }
}

fn valid_id(id: &str) -> bool {
    !id.is_empty()
        && id.len() <= 40
        && id.bytes().all(|b| b.is_ascii_alphanumeric() || b == b'.' || b == b'-')
        && id.bytes().next().is_some_and(|b| b.is_ascii_alphabetic())
}

/// Every chapter of the course, sorted by folder name. A folder without chapter.toml is not a
/// chapter; a broken chapter.toml is an error.
pub fn all(root: &Path) -> Result<Vec<Chapter>> {
    let dir = root.join("chapters");
    if !dir.is_dir() {
        bail!(
            "the course at {} (its course.toml) has no chapters/ folder: each chapter is a folder chapters/<id>_<slug>/ holding chapter.toml",
            root.display()
        );
    }
    let entries = std::fs::read_dir(&dir).with_context(|| format!("cannot list {}", dir.display()))?;
    let mut folders: Vec<PathBuf> =
        entries.filter_map(|e| e.ok()).map(|e| e.path()).filter(|p| p.join(FILE).is_file()).collect();
    folders.sort();
    let chapters = folders.iter().map(|f| Chapter::load(root, f)).collect::<Result<Vec<_>>>()?;
    for (i, a) in chapters.iter().enumerate() {
        if let Some(b) = chapters[i + 1..].iter().find(|b| b.id == a.id) {
            bail!(
                "chapter id '{}' is used by both {} and {}",
                a.id,
                crate::root::show(root, &a.dir),
                crate::root::show(root, &b.dir)
            );
        }
    }
    Ok(chapters)
}

/// The chapter with this id; the error lists the ones there are.
pub fn find(root: &Path, id: &str) -> Result<Chapter> {
    let chapters = all(root)?;
    let known: Vec<String> = chapters.iter().map(|c| c.id.clone()).collect();
    chapters.into_iter().find(|c| c.id == id).with_context(|| {
        if known.is_empty() {
            format!(
                "unknown chapter '{id}': {} has no chapter folders with a chapter.toml",
                root.join("chapters").display()
            )
        } else {
            format!("unknown chapter '{id}' (chapters here: {})", known.join(", "))
        }
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    const GOOD: &str = r#"
id = "ch7.2"
title = "Mini"
seeds = [0, 1]
[model]
name = "robotstudio_so101"
menagerie_ref = "abc"
[loop]
fps = 10
stages = [{ name = "Train", what = "fit", region = "train" }]
[regions]
sources = ["src"]
[[tiers]]
id = "cpu-laptop"
label = "CPU laptop"
[run]
epochs = 40
demos = 16
"#;

    fn parse(text: &str) -> Result<Chapter> {
        Chapter::parse(Path::new("/c"), Path::new("/c/chapters/ch7.2_mini"), text, "chapter.toml")
    }

    #[test]
    fn a_chapter_file_sets_its_run_over_the_defaults() {
        let c = parse(GOOD).unwrap();
        assert_eq!((c.run.epochs, c.run.demos, c.run.steps), (40, 16, RunConfig::DEFAULT.steps));
        assert_eq!(c.registry_path(), Path::new("/c/checks/ch7.2.json"));
        assert_eq!(c.lock_path(), Path::new("/c/chapters/ch7.2_mini/regions.lock"));
        assert_eq!(c.tier_ids(), ["cpu-laptop"]);
        // A tier trains on the CPU unless it names its device, and the check's settings on a
        // tier carry that device.
        assert_eq!(c.tier_device("cpu-laptop"), Device::Cpu);
        let gpu = parse(&GOOD.replace(
            "label = \"CPU laptop\"",
            "label = \"CPU laptop\"\n[[tiers]]\nid = \"t4\"\nlabel = \"T4\"\ndevice = \"cuda\"",
        ))
        .unwrap();
        assert_eq!(gpu.tier_device("t4"), Device::Cuda);
        assert_eq!(
            gpu.check_settings("t4"),
            RunConfig { device: Device::Cuda, ..gpu.check_settings("cpu-laptop") }
        );
    }

    #[test]
    fn mistakes_name_the_file_and_the_key() {
        let e = |t: &str| format!("{:#}", parse(t).unwrap_err());
        // Each [run] mistake is named with its line (before: "chapter.toml: [run]: ..."), the
        // second of two settings too.
        let unknown = e(&GOOD.replace("epochs = 40", "epocs = 40"));
        assert!(unknown.starts_with("chapter.toml:17: [run]: unknown setting 'epocs'"), "{unknown}");
        let typed = e(&GOOD.replace("demos = 16", "demos = \"many\""));
        assert!(
            typed.starts_with("chapter.toml:18: [run]: setting 'demos' = \"many\" is not valid"),
            "{typed}"
        );
        let zero = e(&GOOD.replace("demos = 16", "demos = 0"));
        assert_eq!(zero, "chapter.toml:18: [run]: --demos must be at least 1");
        let broken = e(&GOOD.replace("epochs = 40", "epochs = 40\nbreak = \"obs_swap\""));
        assert!(broken.starts_with("chapter.toml:18: [run]: break would break every clean run"), "{broken}");
        let device = e(&GOOD.replace("epochs = 40", "epochs = 40\ndevice = \"cuda\""));
        assert!(device.starts_with("chapter.toml:18: [run]: device is a hardware tier's"), "{device}");
        let tpu = e(&GOOD.replace("label = \"CPU laptop\"", "label = \"CPU laptop\"\ndevice = \"tpu\""));
        assert_eq!(tpu, "chapter.toml:16: unknown variant `tpu`, expected one of `cpu`, `cuda`, `mps`");
        assert!(e(&GOOD.replace("fps = 10", "fps = 30")).contains("loop.fps = 30"));
        assert!(e(&GOOD.replace("id = \"ch7.2\"", "id = \"ch9\"")).contains("does not match its folder"));
        assert!(e(&GOOD.replace("title = \"Mini\"", "titel = \"Mini\"")).starts_with("chapter.toml:3: "));
        assert!(
            e(&GOOD.replace("sources = [\"src\"]", "sources = [\"../x\"]"))
                .contains("inside the course root")
        );
        assert!(e(&GOOD.replace("epochs = 40", "epochs = 0")).contains("--epochs must be at least 1"));
        // Before, a seed listed twice was "--seeds lists seed 0 twice" at check time, and a
        // tier listed twice was accepted.
        assert_eq!(
            e(&GOOD.replace("seeds = [0, 1]", "seeds = [0, 1, 0]")),
            "chapter.toml: seeds lists seed 0 twice (entry 3); list each seed once"
        );
        let twice = GOOD.replace("[run]", "[[tiers]]\nid = \"cpu-laptop\"\nlabel = \"Again\"\n[run]");
        assert_eq!(
            e(&twice),
            "chapter.toml: tiers: id 'cpu-laptop' is listed twice (tier 2); give each tier its own id"
        );
    }

    #[test]
    fn a_source_folder_the_course_lacks_is_named_with_its_line() {
        let dir = tempfile::tempdir().unwrap();
        let root = dir.path();
        std::fs::write(root.join(crate::root::MARKER), "").unwrap();
        std::fs::create_dir(root.join("src")).unwrap();
        let ch = root.join("chapters/ch7.2_mini");
        let text = GOOD.replace("sources = [\"src\"]", "sources = [\"src\", \"nosuch\"]");
        let e = format!("{:#}", Chapter::parse(root, &ch, &text, "chapter.toml").unwrap_err());
        assert_eq!(e, "chapter.toml:12: regions.sources: 'nosuch' is not a folder of the course");
        assert!(Chapter::parse(root, &ch, GOOD, "chapter.toml").is_ok());
    }

    #[test]
    fn a_source_folder_listed_twice_or_inside_another_is_refused() {
        let e = |sources: &str| {
            let e = format!("{:#}", parse(&GOOD.replace("sources = [\"src\"]", sources)).unwrap_err());
            assert!(!e.contains('\n'), "one line: {e}");
            e
        };
        assert!(e("sources = []").contains("regions.sources is empty, but the loop's stages show regions ("));
        assert_eq!(
            e("sources = [\"src\", \"src\"]"),
            "chapter.toml:12: regions.sources: 'src' is listed twice (also as 'src'); list each folder once"
        );
        assert_eq!(
            e("sources = [\n  \"src\",\n  \"code\",\n  \"./src/\",\n]"),
            "chapter.toml:15: regions.sources: './src/' is listed twice (also as 'src'); list each folder once"
        );
        assert_eq!(
            e("sources = [\"src\", \"src/page\"]"),
            "chapter.toml:12: regions.sources: 'src/page' is inside 'src', which already scans it; drop 'src/page'"
        );
        assert_eq!(
            e("sources = [\"src/page\", \"src\"]"),
            "chapter.toml:12: regions.sources: 'src' holds 'src/page', listed before it, so its files would be scanned twice; drop 'src/page'"
        );
        assert_eq!(
            e("sources = [\"/abs\"]"),
            "chapter.toml:12: regions.sources are folders inside the course root (no absolute paths, no '..')"
        );
        // Folders that only share a prefix of their names are two folders.
        let c =
            parse(&GOOD.replace("sources = [\"src\"]", "sources = [\"src\", \"src2\", \"chapters/x/code\"]"))
                .unwrap();
        assert_eq!(c.sources.len(), 3);
    }

    #[test]
    fn the_shipped_chapter_loads() {
        let root = Path::new(env!("CARGO_MANIFEST_DIR"));
        let c = find(root, "ch5.8").unwrap();
        assert_eq!(c.run, RunConfig::DEFAULT);
        assert_eq!(c.seeds, [0, 1, 2, 3, 4]);
        assert_eq!(c.model.menagerie_ref, crate::fetch::DEFAULT_REF);
        assert!(format!("{:#}", find(root, "ch9.9").unwrap_err()).contains("chapters here: ch5.8"));
    }
}
