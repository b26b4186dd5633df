//! Two of the page's lesson figures, drawn as SVG at build time (they read with JavaScript
//! off): the training loss per epoch of the clean and the `--break obs_swap` run on one chart,
//! and every held-out episode's final tip-to-box distance per policy against the tolerance.

use std::fmt::Write as _;

use anyhow::{Result, bail};

use super::html::esc;
use crate::report::Metrics;

/// What the two figures need from the first seed's runs (their metrics.json files).
pub struct Runs {
    pub seed: u64,
    pub clean: RunFigures,
    /// The `--break obs_swap` run of the same seed, trained again from scratch.
    pub broken: Option<RunFigures>,
}

pub struct RunFigures {
    pub epoch_loss: Vec<f64>,
    pub clone_rate: f64,
    pub loss_bits: String,
    pub tol: f64,
    /// (policy key in metrics.json, final distances of the held-out episodes)
    pub distances: Vec<(String, Vec<f64>)>,
}

impl RunFigures {
    /// From one run's metrics.json, read with the writer's own type (`report::Metrics`);
    /// `origin` names the file in errors.
    pub fn read(text: &str, origin: &str) -> Result<RunFigures> {
        RunFigures::from_metrics(&super::inputs::parse_json::<Metrics>(text, origin)?, origin)
    }

    pub fn from_metrics(m: &Metrics, origin: &str) -> Result<RunFigures> {
        // The log axis needs positive losses; a run that trained nothing has none.
        if m.epoch_loss.is_empty() || m.epoch_loss.iter().any(|l| !(l.is_finite() && *l > 0.0)) {
            bail!("{origin}: epoch_loss must hold positive finite losses, one per epoch");
        }
        let distances = ["clone", "obs_swap_clone", "noop", "random", "expert"]
            .into_iter()
            .filter_map(|key| m.final_distances.get(key).map(|d| (key.to_string(), d.clone())))
            .collect();
        Ok(RunFigures {
            epoch_loss: m.epoch_loss.clone(),
            clone_rate: m.rates.clone,
            loss_bits: m.final_loss_bits.clone(),
            tol: m.success_tol,
            distances,
        })
    }
}

const W: f64 = 640.0;
const LEFT: f64 = 70.0;
const RIGHT: f64 = 20.0;

/// Loss per epoch on a log axis, the clean run solid and the broken run dashed over it.
pub fn losses_figure(runs: &Runs) -> String {
    let clean = &runs.clean;
    let (h, top, bottom) = (260.0, 20.0, 40.0);
    let all: Vec<f64> = clean
        .epoch_loss
        .iter()
        .chain(runs.broken.iter().flat_map(|b| b.epoch_loss.iter()))
        .copied()
        .collect();
    let (lo, hi) =
        (all.iter().copied().fold(f64::INFINITY, f64::min), all.iter().copied().fold(0.0, f64::max));
    let (dec_lo, dec_hi) = (lo.log10().floor(), hi.log10().ceil().max(lo.log10().floor() + 1.0));
    let epochs = clean.epoch_loss.len().max(runs.broken.as_ref().map_or(0, |b| b.epoch_loss.len())).max(2);
    let px = |e: usize| LEFT + (W - LEFT - RIGHT) * e as f64 / (epochs - 1) as f64;
    let py = |l: f64| top + (h - top - bottom) * (dec_hi - l.log10()) / (dec_hi - dec_lo);
    let path = |ls: &[f64]| -> String {
        let mut d = String::new();
        for (e, l) in ls.iter().enumerate() {
            let _ = write!(d, "{}{:.1},{:.1}", if e == 0 { "M" } else { " L" }, px(e), py(*l));
        }
        d
    };
    let same = runs.broken.as_ref().map(|b| b.epoch_loss == clean.epoch_loss);
    let summary = match (&runs.broken, same) {
        (Some(b), Some(true)) => format!(
            "The clean run and the --break obs_swap run of seed {} have the same training loss at every one of the {} epochs, to the bit (final loss bits {} and {}): one curve. Deployed, the clean clone reaches {} of held-out placements, the broken one {}.",
            runs.seed,
            clean.epoch_loss.len(),
            clean.loss_bits,
            b.loss_bits,
            pct(clean.clone_rate),
            pct(b.clone_rate)
        ),
        (Some(b), _) => format!(
            "The clean and the --break obs_swap run of seed {} trained DIFFERENT losses (final loss bits {} and {}): the break reached training. Deployed: clean {}, broken {}.",
            runs.seed,
            clean.loss_bits,
            b.loss_bits,
            pct(clean.clone_rate),
            pct(b.clone_rate)
        ),
        (None, _) => format!("The training loss of seed {} per epoch.", runs.seed),
    };
    let mut s = format!(
        "<figure class=\"figure losses\" id=\"losses\">\n<svg class=\"losses-svg\" viewBox=\"0 0 {W:.0} {h:.0}\" width=\"{W:.0}\" height=\"{h:.0}\" role=\"img\" aria-labelledby=\"losses-title losses-desc\"><title id=\"losses-title\">Training loss per epoch, clean and --break obs_swap</title><desc id=\"losses-desc\">{}</desc>\n",
        esc(&summary)
    );
    let mut d = dec_lo;
    while d <= dec_hi + 1e-9 {
        let y = py(10f64.powf(d));
        let _ = write!(
            s,
            "<line class=\"grid\" x1=\"{LEFT:.1}\" y1=\"{y:.1}\" x2=\"{:.1}\" y2=\"{y:.1}\"/><text class=\"tick\" x=\"{:.1}\" y=\"{:.1}\" text-anchor=\"end\">1e{d:.0}</text>",
            W - RIGHT,
            LEFT - 6.0,
            y + 4.0
        );
        d += 1.0;
    }
    for e in [0, epochs / 2, epochs - 1] {
        let _ = write!(
            s,
            "<text class=\"tick\" x=\"{:.1}\" y=\"{:.1}\" text-anchor=\"middle\">{}</text>",
            px(e),
            h - bottom + 16.0,
            e + 1
        );
    }
    let _ = write!(
        s,
        "<text class=\"axis-label\" x=\"{:.1}\" y=\"{:.1}\" text-anchor=\"middle\">epoch</text>",
        (LEFT + W - RIGHT) / 2.0,
        h - 6.0
    );
    let _ = write!(
        s,
        "<path class=\"loss-line clean\" d=\"{}\"><title>clean run</title></path>",
        path(&clean.epoch_loss)
    );
    if let Some(b) = &runs.broken {
        let _ = write!(
            s,
            "<path class=\"loss-line broken\" d=\"{}\"><title>--break obs_swap run</title></path>",
            path(&b.epoch_loss)
        );
    }
    s.push_str("</svg>\n<ul class=\"losses-legend\">");
    let _ = write!(
        s,
        "<li><span class=\"key clean\"></span> clean run: clone success {}</li>",
        pct(clean.clone_rate)
    );
    if let Some(b) = &runs.broken {
        let _ = write!(
            s,
            "<li><span class=\"key broken\"></span> <code>--break obs_swap</code> run: clone success {}</li>",
            pct(b.clone_rate)
        );
    }
    let _ = writeln!(s, "</ul>\n<figcaption>{}</figcaption>\n</figure>", esc(&summary));
    s
}

fn pct(r: f64) -> String {
    format!("{r:.2}")
}

fn label(key: &str) -> &'static str {
    match key {
        "clone" => "clone",
        "obs_swap_clone" => "clone, obs_swap",
        "noop" => "no-op",
        "random" => "random",
        _ => "scripted expert",
    }
}

fn class(key: &str) -> &'static str {
    match key {
        "clone" => "clone",
        "obs_swap_clone" => "broken",
        "noop" => "noop",
        "random" => "random",
        _ => "expert",
    }
}

/// Every held-out episode's final distance as a dot, one row per policy, with the tolerance.
pub fn distances_figure(runs: &Runs) -> String {
    let r = &runs.clean;
    let (row_h, top, label_w) = (34.0, 24.0, 130.0);
    let h = top + row_h * r.distances.len() as f64 + 34.0;
    let max = r.distances.iter().flat_map(|(_, d)| d.iter()).copied().fold(r.tol * 2.0, f64::max) * 1.05;
    let px = |d: f64| label_w + (W - label_w - RIGHT) * d / max;
    let mut rows_text = Vec::new();
    let mut body = String::new();
    for (i, (key, ds)) in r.distances.iter().enumerate() {
        let y = top + row_h * i as f64 + row_h / 2.0;
        let inside = ds.iter().filter(|d| **d < r.tol).count();
        let median = {
            let mut v = ds.clone();
            v.sort_by(f64::total_cmp);
            if v.is_empty() { f64::NAN } else { v[v.len() / 2] }
        };
        rows_text.push(format!("{}: {inside} of {} inside, median {:.3} m", label(key), ds.len(), median));
        let _ = write!(
            body,
            "<g class=\"dist-row {}\" data-policy=\"{key}\"><text class=\"rate-label\" x=\"{:.1}\" y=\"{:.1}\" text-anchor=\"end\">{}</text><line class=\"dist-track\" x1=\"{label_w:.1}\" y1=\"{y:.1}\" x2=\"{:.1}\" y2=\"{y:.1}\"/>",
            class(key),
            label_w - 10.0,
            y + 4.0,
            label(key),
            W - RIGHT
        );
        for (e, d) in ds.iter().enumerate() {
            // A little vertical jitter by episode index keeps coincident dots apart.
            let dy = ((e % 5) as f64 - 2.0) * 2.5;
            let _ = write!(
                body,
                "<circle class=\"dist-dot\" cx=\"{:.1}\" cy=\"{:.1}\" r=\"3\"><title>episode {e}: {d:.3} m</title></circle>",
                px(*d),
                y + dy
            );
        }
        body.push_str("</g>\n");
    }
    let summary = format!(
        "Final tip-to-box distance of each of seed {}'s held-out episodes, per policy; the tolerance is {} m. {}.",
        runs.seed,
        r.tol,
        rows_text.join("; ")
    );
    let mut s = format!(
        "<figure class=\"figure distances\" id=\"distances\">\n<svg class=\"distances-svg\" viewBox=\"0 0 {W:.0} {h:.0}\" width=\"{W:.0}\" height=\"{h:.0}\" role=\"img\" aria-labelledby=\"distances-title distances-desc\"><title id=\"distances-title\">Final distance to the box per held-out episode</title><desc id=\"distances-desc\">{}</desc>\n",
        esc(&summary)
    );
    let tx = px(r.tol);
    let _ = write!(
        s,
        "<line class=\"tol-line\" x1=\"{tx:.1}\" y1=\"{:.1}\" x2=\"{tx:.1}\" y2=\"{:.1}\"/><text class=\"tick\" x=\"{tx:.1}\" y=\"14\" text-anchor=\"middle\">tolerance {} m</text>",
        top - 4.0,
        h - 30.0,
        r.tol
    );
    for k in 0..=4 {
        let d = max * k as f64 / 4.0;
        let _ = write!(
            s,
            "<text class=\"tick\" x=\"{:.1}\" y=\"{:.1}\" text-anchor=\"middle\">{d:.2}</text>",
            px(d),
            h - 16.0
        );
    }
    let _ = write!(
        s,
        "<text class=\"axis-label\" x=\"{:.1}\" y=\"{:.1}\" text-anchor=\"middle\">final distance (m)</text>",
        (label_w + W - RIGHT) / 2.0,
        h - 2.0
    );
    s.push_str(&body);
    s.push_str("</svg>\n<ul class=\"dist-summary\">");
    for t in &rows_text {
        let _ = write!(s, "<li>{}</li>", esc(t));
    }
    let _ = writeln!(
        s,
        "</ul>\n<figcaption>Each dot is one held-out episode of seed {}; left of the line is a success. A rate says how often; this says by how much.</figcaption>\n</figure>",
        runs.seed
    );
    s
}
