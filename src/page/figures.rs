//! The page's figures drawn from the measured run, as SVG and HTML at build time: the replay
//! of one held-out episode (a static poster, and controls the script brings to life), the
//! success rates per policy, and the chapter's loop with each stage linked to its code.

use std::collections::BTreeSet;
use std::fmt::Write as _;

use super::html::{esc, mean, metres, rate, script_json, seed_list};
use crate::chapter::LoopStage;
use crate::claims::SeedFigures;
use crate::report::{Rollout, Rollouts};
use crate::verify::Report;

/// Half the box's footprint side (the box is 0.04 m x 0.04 m seen from above).
const BOX_HALF: f64 = 0.02;

struct View {
    x0: f64,
    x1: f64,
    y0: f64,
    y1: f64,
    scale: f64,
    left: f64,
    top: f64,
    step: f64,
}

impl View {
    fn fit(r: &Rollouts) -> View {
        let mut xs = vec![0.0, r.box_pos[0] - r.success_tol, r.box_pos[0] + r.success_tol];
        let mut ys = vec![0.0, r.box_pos[1] - r.success_tol, r.box_pos[1] + r.success_tol];
        for t in r.clone.tip.iter().chain(&r.obs_swap.tip) {
            xs.push(t[0]);
            ys.push(t[1]);
        }
        let lo = |v: &[f64]| v.iter().copied().fold(f64::INFINITY, f64::min);
        let hi = |v: &[f64]| v.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        let span = (hi(&xs) - lo(&xs)).max(hi(&ys) - lo(&ys));
        let step = if span <= 0.6 {
            0.05
        } else if span <= 1.2 {
            0.1
        } else {
            0.25
        };
        // Pad a little, then snap outwards to whole ticks so the frame ends on a label.
        let snap_lo = |v: f64| ((v - 0.015) / step).floor() * step;
        let snap_hi = |v: f64| ((v + 0.015) / step).ceil() * step;
        let (x0, x1) = (snap_lo(lo(&xs)), snap_hi(hi(&xs)));
        let (y0, y1) = (snap_lo(lo(&ys)), snap_hi(hi(&ys)));
        // One scale for both axes: the tolerance circle must look like a circle.
        let scale = (520.0 / (x1 - x0)).min(420.0 / (y1 - y0));
        View { x0, x1, y0, y1, scale, left: 64.0, top: 16.0, step }
    }

    fn width(&self) -> f64 {
        self.left + (self.x1 - self.x0) * self.scale + 24.0
    }

    fn height(&self) -> f64 {
        self.top + (self.y1 - self.y0) * self.scale + 48.0
    }

    fn px(&self, x: f64, y: f64) -> (f64, f64) {
        (self.left + (x - self.x0) * self.scale, self.top + (self.y1 - y) * self.scale)
    }

    fn path(&self, tip: &[[f64; 3]]) -> String {
        let mut d = String::new();
        for (i, t) in tip.iter().enumerate() {
            let (x, y) = self.px(t[0], t[1]);
            let _ = write!(d, "{}{x:.1} {y:.1}", if i == 0 { "M" } else { " L" });
        }
        d
    }

    fn ticks(&self, from: f64, to: f64) -> Vec<f64> {
        let n = ((to - from) / self.step).round() as i64;
        (0..=n).map(|k| from + k as f64 * self.step).collect()
    }

    /// Grid, axes with tick labels in metres, robot base, box and tolerance circle.
    fn scene(&self, r: &Rollouts) -> String {
        let mut s = String::new();
        let (l, t) = (self.left, self.top);
        let (rgt, bot) = self.px(self.x1, self.y0);
        s.push_str("<g class=\"grid\">");
        for x in self.ticks(self.x0, self.x1) {
            let (px, _) = self.px(x, 0.0);
            let _ = write!(s, "<line x1=\"{px:.1}\" y1=\"{t:.1}\" x2=\"{px:.1}\" y2=\"{bot:.1}\"/>");
        }
        for y in self.ticks(self.y0, self.y1) {
            let (_, py) = self.px(0.0, y);
            let _ = write!(s, "<line x1=\"{l:.1}\" y1=\"{py:.1}\" x2=\"{rgt:.1}\" y2=\"{py:.1}\"/>");
        }
        s.push_str("</g>\n<g class=\"axis\">");
        let _ = write!(
            s,
            "<rect class=\"frame\" x=\"{l:.1}\" y=\"{t:.1}\" width=\"{:.1}\" height=\"{:.1}\"/>",
            rgt - l,
            bot - t
        );
        // Axes through the base, so the origin reads as "the robot stands here".
        let (ox, oy) = self.px(0.0, 0.0);
        let _ = write!(
            s,
            "<line class=\"zero\" x1=\"{ox:.1}\" y1=\"{t:.1}\" x2=\"{ox:.1}\" y2=\"{bot:.1}\"/>\
<line class=\"zero\" x1=\"{l:.1}\" y1=\"{oy:.1}\" x2=\"{rgt:.1}\" y2=\"{oy:.1}\"/>"
        );
        for x in self.ticks(self.x0, self.x1) {
            let (px, _) = self.px(x, 0.0);
            let _ = write!(
                s,
                "<text class=\"tick\" x=\"{px:.1}\" y=\"{:.1}\" text-anchor=\"middle\">{}</text>",
                bot + 16.0,
                metres(x, 2)
            );
        }
        for y in self.ticks(self.y0, self.y1) {
            let (_, py) = self.px(0.0, y);
            let _ = write!(
                s,
                "<text class=\"tick\" x=\"{:.1}\" y=\"{:.1}\" text-anchor=\"end\">{}</text>",
                l - 6.0,
                py + 4.0,
                metres(y, 2)
            );
        }
        let _ = write!(
            s,
            "<text class=\"axis-title\" x=\"{:.1}\" y=\"{:.1}\" text-anchor=\"middle\">x (m), away from the base</text>\
<text class=\"axis-title\" transform=\"translate({:.1} {:.1}) rotate(-90)\" text-anchor=\"middle\">y (m)</text>",
            (l + rgt) / 2.0,
            bot + 36.0,
            l - 46.0,
            (t + bot) / 2.0
        );
        s.push_str("</g>\n");
        let _ = writeln!(
            s,
            "<g class=\"base\"><circle cx=\"{ox:.1}\" cy=\"{oy:.1}\" r=\"9\"/><text x=\"{:.1}\" y=\"{:.1}\">base</text></g>",
            ox + 12.0,
            oy - 10.0
        );
        let (bx, by) = (r.box_pos[0], r.box_pos[1]);
        let (cx, cy) = self.px(bx, by);
        let (rx, ry) = self.px(bx - BOX_HALF, by + BOX_HALF);
        let side = 2.0 * BOX_HALF * self.scale;
        let _ = writeln!(
            s,
            "<circle class=\"tolerance\" cx=\"{cx:.1}\" cy=\"{cy:.1}\" r=\"{:.1}\"/>\
<rect class=\"box\" x=\"{rx:.1}\" y=\"{ry:.1}\" width=\"{side:.1}\" height=\"{side:.1}\"/>\
<text class=\"box-label\" x=\"{cx:.1}\" y=\"{:.1}\" text-anchor=\"middle\">box</text>\
<text class=\"tol-label\" x=\"{cx:.1}\" y=\"{:.1}\" text-anchor=\"middle\">{} m</text>",
            r.success_tol * self.scale,
            cy + side / 2.0 + 14.0,
            cy - r.success_tol * self.scale - 5.0,
            metres(r.success_tol, 2)
        );
        s
    }
}

fn outcome(r: &Rollout, tol: f64) -> String {
    format!(
        "{} m from the box, {} the {} m tolerance: {}",
        metres(r.final_distance, 3),
        if r.final_distance < tol { "inside" } else { "outside" },
        metres(tol, 2),
        if r.success { "a success" } else { "a miss" }
    )
}

fn replay_summary(r: &Rollouts, rep: &Report, seed: u64) -> String {
    let mut s = format!(
        "Held-out episode {} (env seed {}), box at x = {} m, y = {} m. \
The clone's tip ends {}. With <code>--break obs_swap</code> (same box, same weights) it ends {}.",
        r.episode,
        r.env_seed,
        metres(r.box_pos[0], 3),
        metres(r.box_pos[1], 3),
        outcome(&r.clone, r.success_tol),
        outcome(&r.obs_swap, r.success_tol),
    );
    let row = rep.per_seed.iter().find(|p| p.seed == seed).unwrap_or(&rep.per_seed[0]);
    let _ = write!(
        s,
        " Success rates over seed {}'s held-out episodes: clone {}, clone with obs_swap {}, no-op {}, random {}.",
        row.seed,
        rate(row.clean.clone),
        rate(row.obs_swap.clone),
        rate(row.clean.noop),
        rate(row.clean.random)
    );
    s
}

/// The replay of the first seed's held-out episode 0; `fps` turns frames into seconds.
pub(super) fn replay_figure(r: &Rollouts, rep: &Report, fps: u32) -> String {
    let view = View::fit(r);
    let (w, h) = (view.width(), view.height());
    let scene = view.scene(r);
    let clone_d = view.path(&r.clone.tip);
    let swap_d = view.path(&r.obs_swap.tip);
    let (sx, sy) = view.px(r.clone.tip[0][0], r.clone.tip[0][1]);
    let last = r.clone.tip.len() - 1;
    let summary = replay_summary(r, rep, rep.seeds.first().copied().unwrap_or(0));
    let desc = format!(
        "Top-down view with the robot base at the origin, x pointing away from the base. \
Both tip paths start at the rest pose. The clone's path ends {}; the obs_swap path ends {}. \
Distance is measured in 3-D, so the circle is the tolerance's footprint at the box.",
        outcome(&r.clone, r.success_tol),
        outcome(&r.obs_swap, r.success_tol)
    );
    let end_marker = |ro: &Rollout, class: &str, label: &str| -> String {
        let t = ro.tip[last];
        let (x, y) = view.px(t[0], t[1]);
        format!(
            "<g class=\"end {class}\"><circle cx=\"{x:.1}\" cy=\"{y:.1}\" r=\"6\"/>\
<text x=\"{:.1}\" y=\"{:.1}\">{label} end, {} m</text></g>",
            x + 10.0,
            y + 4.0,
            metres(ro.final_distance, 3)
        )
    };
    let start = format!(
        "<g class=\"start\"><rect x=\"{:.1}\" y=\"{:.1}\" width=\"9\" height=\"9\"/>\
<text x=\"{:.1}\" y=\"{:.1}\" text-anchor=\"end\">start</text></g>",
        sx - 4.5,
        sy - 4.5,
        sx - 8.0,
        sy - 8.0
    );

    let mut out = String::from("<figure class=\"figure replay\" id=\"replay\">\n");
    // The poster: both paths and both endings, readable without JavaScript.
    let _ = write!(
        out,
        "<div id=\"poster\" class=\"poster\">\n\
<svg class=\"replay-svg\" viewBox=\"0 0 {w:.0} {h:.0}\" width=\"{w:.0}\" height=\"{h:.0}\" role=\"img\" aria-labelledby=\"poster-title poster-desc\">\
<title id=\"poster-title\">Tip paths of the clone and of the obs_swap clone, seen from above</title>\
<desc id=\"poster-desc\">{desc}</desc>\n{scene}\
<path class=\"replay-path broken\" d=\"{swap_d}\"/><path class=\"replay-path clone\" d=\"{clone_d}\"/>\n\
{start}{}{}\n</svg>\n\
<p class=\"legend\"><span class=\"key clone\"></span>clone <span class=\"key broken\"></span>clone with obs_swap \
<span class=\"key box\"></span>box <span class=\"key tolerance\"></span>tolerance</p>\n\
<p class=\"figure-text\">{summary}</p>\n</div>\n",
        end_marker(&r.clone, "clone", "clone"),
        end_marker(&r.obs_swap, "broken", "obs_swap"),
        desc = esc(&desc),
    );

    // The interactive replay, shown only once the script has run.
    let pts = |ro: &Rollout| -> serde_json::Value {
        serde_json::Value::Array(
            ro.tip
                .iter()
                .map(|t| {
                    let (x, y) = view.px(t[0], t[1]);
                    serde_json::json!([(x * 10.0).round() / 10.0, (y * 10.0).round() / 10.0])
                })
                .collect(),
        )
    };
    let data = serde_json::json!({
        "frames": r.clone.tip.len(),
        "hz": fps,
        "tol": r.success_tol,
        "rollouts": {
            "clone": {"label": "Clone", "d": clone_d, "pts": pts(&r.clone), "dist": r.clone.distance},
            "broken": {"label": "Clone with obs_swap", "d": swap_d, "pts": pts(&r.obs_swap), "dist": r.obs_swap.distance},
        }
    });
    let (tx, ty) = view.px(r.clone.tip[last][0], r.clone.tip[last][1]);
    let _ = write!(
        out,
        "<div id=\"replay-interactive\" class=\"js-only replay-interactive\">\n\
<div class=\"replay-controls\" role=\"group\" aria-label=\"Which rollout to show\">\
<button type=\"button\" id=\"replay-toggle-clone\" class=\"toggle clone\" aria-pressed=\"true\">Clone</button>\
<button type=\"button\" id=\"replay-toggle-broken\" class=\"toggle broken\" aria-pressed=\"false\">Broken: obs_swap</button></div>\n\
<svg class=\"replay-svg\" viewBox=\"0 0 {w:.0} {h:.0}\" width=\"{w:.0}\" height=\"{h:.0}\" role=\"img\" aria-labelledby=\"replay-title replay-desc\">\
<title id=\"replay-title\">Replay of the gripper tip, seen from above</title>\
<desc id=\"replay-desc\">{desc}</desc>\n{scene}\
<path id=\"replay-ghost\" class=\"replay-ghost\" d=\"{swap_d}\"/>\
<path id=\"replay-path\" class=\"replay-path clone\" d=\"{clone_d}\"/>\n{start}\
<circle id=\"replay-tip\" class=\"replay-tip clone\" cx=\"{tx:.1}\" cy=\"{ty:.1}\" r=\"7\"/>\n</svg>\n\
<p class=\"legend\"><span class=\"key shown\"></span>rollout shown <span class=\"key ghost\"></span>the other rollout \
<span class=\"key box\"></span>box <span class=\"key tolerance\"></span>tolerance</p>\n\
<div class=\"scrub\"><button type=\"button\" id=\"replay-play\" class=\"play\">Play</button>\
<label for=\"replay-scrubber\">Frame</label>\
<input type=\"range\" id=\"replay-scrubber\" min=\"0\" max=\"{last}\" step=\"1\" value=\"{last}\"></div>\n\
<p id=\"replay-readout\" class=\"readout\" aria-live=\"polite\">Clone, frame {last} of {last}: tip {} m from the box</p>\n\
<p class=\"figure-text\">{summary}</p>\n\
<script type=\"application/json\" id=\"replay-data\">{}</script>\n</div>\n",
        metres(r.clone.distance[last], 3),
        script_json(&data),
        desc = esc(&desc),
    );
    let _ = write!(
        out,
        "<figcaption>The gripper tip over the {} frames (the start and {} control steps) of held-out episode {}, \
seen from above, robot base at the origin. Without JavaScript a still picture with both paths \
in full takes the place of the controls.</figcaption>\n</figure>\n",
        r.clone.tip.len(),
        last,
        r.episode
    );
    out
}

// ---------------------------------------------------------------------------------------------
// Success-rate bars.

struct Bar {
    label: &'static str,
    class: &'static str,
    values: Vec<(u64, f64)>,
    /// The rate's pooled 95% interval, and the distinct episodes behind it.
    ci: [f64; 2],
    episodes: usize,
}

fn bars(rep: &Report) -> Vec<Bar> {
    let pick = |f: fn(&SeedFigures) -> f64| -> Vec<(u64, f64)> {
        rep.per_seed.iter().map(|r| (r.seed, f(r))).collect()
    };
    let (ci, n) = (&rep.pooled.ci95, &rep.pooled.episodes);
    vec![
        Bar {
            label: "clone",
            class: "clone",
            values: pick(|r| r.clean.clone),
            ci: ci.clone_success_ci95,
            episodes: n.clone_episodes,
        },
        Bar {
            label: "no-op",
            class: "noop",
            values: pick(|r| r.clean.noop),
            ci: ci.noop_success_ci95,
            episodes: n.noop_episodes,
        },
        Bar {
            label: "random",
            class: "random",
            values: pick(|r| r.clean.random),
            ci: ci.random_success_ci95,
            episodes: n.random_episodes,
        },
        Bar {
            label: "clone, obs_swap",
            class: "broken",
            values: pick(|r| r.obs_swap.clone),
            ci: ci.obs_swap_clone_success_ci95,
            episodes: n.obs_swap_clone_episodes,
        },
        Bar {
            label: "scripted expert",
            class: "expert",
            values: pick(|r| r.clean.expert),
            ci: ci.expert_success_ci95,
            episodes: n.expert_episodes,
        },
    ]
}

/// Success rate per policy: the mean over seeds as a bar, each seed a dot, the pooled interval
/// a whisker; and the same numbers as a table.
pub(super) fn rates_figure(rep: &Report) -> String {
    let bars = bars(rep);
    let (label_w, track_w, row_h, top) = (130.0, 360.0, 36.0, 26.0);
    let width = label_w + track_w + 300.0;
    let height = top + row_h * bars.len() as f64 + 10.0;
    let summary: Vec<String> = bars
        .iter()
        .map(|b| {
            let v: Vec<f64> = b.values.iter().map(|x| x.1).collect();
            format!("{} {}", b.label, rate(mean(&v)))
        })
        .collect();
    let aria = format!("Success rates, mean over the seeds measured: {}.", summary.join(", "));
    let mut s = format!(
        "<figure class=\"figure rates\" id=\"rates\">\n\
<svg class=\"rates-svg\" viewBox=\"0 0 {width:.0} {height:.0}\" width=\"{width:.0}\" height=\"{height:.0}\" role=\"img\" aria-labelledby=\"rates-title rates-desc\">\
<title id=\"rates-title\">Success rate per policy</title><desc id=\"rates-desc\">{}</desc>\n",
        esc(&aria)
    );
    for k in 0..=4 {
        let v = k as f64 / 4.0;
        let x = label_w + v * track_w;
        let _ = write!(
            s,
            "<line class=\"rate-grid\" x1=\"{x:.1}\" y1=\"{:.1}\" x2=\"{x:.1}\" y2=\"{:.1}\"/>\
<text class=\"tick\" x=\"{x:.1}\" y=\"14\" text-anchor=\"middle\">{v:.2}</text>",
            top - 6.0,
            height - 6.0
        );
    }
    for (i, b) in bars.iter().enumerate() {
        let y = top + i as f64 * row_h;
        let v: Vec<f64> = b.values.iter().map(|x| x.1).collect();
        let (m, lo, hi) =
            (mean(&v), v.iter().copied().fold(1.0, f64::min), v.iter().copied().fold(0.0, f64::max));
        let spread = if v.len() > 1 && hi > lo {
            format!(" ({}\u{2013}{})", rate(lo), rate(hi))
        } else {
            String::new()
        };
        let seeds =
            if v.len() == 1 { format!("seed {}", b.values[0].0) } else { format!("{} seeds", v.len()) };
        let _ = write!(
            s,
            "<g class=\"rate-row {class}\" data-policy=\"{label}\">\
<text class=\"rate-label\" x=\"{:.1}\" y=\"{:.1}\" text-anchor=\"end\">{label}</text>\
<rect class=\"rate-track\" x=\"{label_w:.1}\" y=\"{:.1}\" width=\"{track_w:.1}\" height=\"16\"/>\
<rect class=\"rate-bar\" x=\"{label_w:.1}\" y=\"{:.1}\" width=\"{:.1}\" height=\"16\"/>",
            label_w - 10.0,
            y + 13.0,
            y + 1.0,
            y + 1.0,
            (m * track_w).max(1.5),
            class = b.class,
            label = b.label,
        );
        // The interval as a whisker across the bar, drawn before the seed dots.
        let [lo, hi] = b.ci;
        {
            let (x0, x1, yc) = (label_w + lo * track_w, label_w + hi * track_w, y + 9.0);
            let episodes = b.episodes;
            let _ = write!(
                s,
                "<g class=\"rate-ci\"><title>95% interval over {episodes} episodes: {} to {}</title>\
<line x1=\"{x0:.1}\" y1=\"{yc:.1}\" x2=\"{x1:.1}\" y2=\"{yc:.1}\"/>\
<line x1=\"{x0:.1}\" y1=\"{:.1}\" x2=\"{x0:.1}\" y2=\"{:.1}\"/>\
<line x1=\"{x1:.1}\" y1=\"{:.1}\" x2=\"{x1:.1}\" y2=\"{:.1}\"/></g>",
                rate(lo),
                rate(hi),
                yc - 6.0,
                yc + 6.0,
                yc - 6.0,
                yc + 6.0
            );
        }
        let ci_text = format!(" [{}, {}]", rate(lo), rate(hi));
        for (seed, val) in &b.values {
            let _ = write!(
                s,
                "<circle class=\"rate-seed\" cx=\"{:.1}\" cy=\"{:.1}\" r=\"3.5\"><title>seed {seed}: {}</title></circle>",
                label_w + val * track_w,
                y + 9.0,
                rate(*val)
            );
        }
        let _ = writeln!(
            s,
            "<text class=\"rate-value\" x=\"{:.1}\" y=\"{:.1}\">{}{ci_text}{spread} \u{b7} {seeds}</text></g>",
            label_w + track_w + 10.0,
            y + 13.0,
            rate(m)
        );
    }
    s.push_str("</svg>\n");

    // The same numbers as a table: the figure's text alternative, and what survives printing.
    s.push_str("<table class=\"rates-table\">\n<caption>Success rate per seed (fraction of held-out episodes that ended within the tolerance)</caption>\n<thead><tr><th scope=\"col\">Seed</th><th scope=\"col\">Clone</th><th scope=\"col\">No-op</th><th scope=\"col\">Random</th><th scope=\"col\">Clone, obs_swap</th><th scope=\"col\">Expert</th><th scope=\"col\">Final training loss</th></tr></thead>\n<tbody>\n");
    for (k, r) in rep.per_seed.iter().enumerate() {
        let _ = write!(s, "<tr><th scope=\"row\">{}</th>", r.seed);
        for b in &bars {
            let _ = write!(s, "<td>{}</td>", rate(b.values[k].1));
        }
        let _ = writeln!(s, "<td>{:.2e}</td></tr>", r.final_loss);
    }
    // The pooled interval per column, as the table's last row.
    let _ = write!(s, "</tbody>\n<tfoot><tr><th scope=\"row\">95% interval, pooled</th>");
    for b in &bars {
        let _ = write!(s, "<td>{} to {} over {}</td>", rate(b.ci[0]), rate(b.ci[1]), b.episodes);
    }
    s.push_str("<td></td></tr></tfoot>\n");
    let counts: Vec<String> = bars.iter().map(|b| format!("{}: {}", b.label, b.episodes)).collect();
    let interval_note = format!(
        " The whiskers are 95% Wilson score intervals over the seeds' held-out episodes pooled, an evaluation that several seeds made on the same inputs counted once (episodes {}).",
        counts.join("; ")
    );
    s.push_str("</table>\n");
    let _ = writeln!(
        s,
        "<figcaption>Bars are the mean over seeds {}; each dot is one seed.{} {}</figcaption>\n</figure>",
        seed_list(&rep.per_seed.iter().map(|r| r.seed).collect::<Vec<_>>()),
        esc(&interval_note),
        esc(&aria)
    );
    s
}

// ---------------------------------------------------------------------------------------------
// The loop diagram.

/// The chapter's stages in order, each linked to its region when the page shows that region.
pub(super) fn loop_figure(stages: &[LoopStage], shown: &BTreeSet<String>) -> String {
    let n = stages.len();
    let mut s = format!(
        "<figure class=\"figure loop\" id=\"loop\">\n<ol class=\"loop-stages\" aria-label=\"The loop in {n} stage{}\">\n",
        if n == 1 { "" } else { "s" }
    );
    for (i, st) in stages.iter().enumerate() {
        let name = esc(&st.name);
        let title = if shown.contains(&st.region) {
            format!("<a href=\"#region-{}\">{name}</a>", esc(&st.region))
        } else {
            name
        };
        let _ = writeln!(
            s,
            "<li><span class=\"stage-n\">{}</span><span class=\"stage-name\">{title}</span><span class=\"stage-what\">{}</span></li>",
            i + 1,
            esc(&st.what)
        );
    }
    s.push_str("</ol>\n<figcaption>The loop this chapter runs, one stage feeding the next. Each stage links to its code.</figcaption>\n</figure>\n");
    s
}
