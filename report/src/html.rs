//! The page: one HTML file with every figure inline (SVG), the frame strips inline (PNG data
//! URLs), the tables and the provenance. Nothing is fetched: it opens offline, from a USB stick
//! or an e-mail attachment, and prints.

use std::fmt::Write as _;
use std::path::Path;

use scenarios::history::goal_changes;

use crate::figures::{Figure, Kind};
use crate::input::{ReportInput, ReportRun};

/// Escapes text for HTML element content and attribute values.
pub fn esc(s: &str) -> String {
    let mut out = String::with_capacity(s.len());
    for c in s.chars() {
        match c {
            '&' => out.push_str("&amp;"),
            '<' => out.push_str("&lt;"),
            '>' => out.push_str("&gt;"),
            '"' => out.push_str("&quot;"),
            '\'' => out.push_str("&#39;"),
            _ => out.push(c),
        }
    }
    out
}

const STYLE: &str = r#"
:root { --ink: #1a1a1a; --muted: #5a5a5a; --rule: #d0d0d0; --accent: #0072b2; }
* { box-sizing: border-box; }
body { font: 15px/1.45 "DejaVu Sans", system-ui, sans-serif; color: var(--ink); margin: 0 auto;
       max-width: 1020px; padding: 0 18px 48px; }
h1 { font-size: 24px; margin: 22px 0 4px; }
h2 { font-size: 19px; margin: 30px 0 8px; border-bottom: 2px solid var(--rule); padding-bottom: 3px; }
p.lead { color: var(--muted); margin: 0 0 12px; }
nav a { margin-right: 14px; color: var(--accent); }
figure { margin: 14px 0 22px; break-inside: avoid; page-break-inside: avoid; }
figure svg { width: 100%; height: auto; display: block; border: 1px solid var(--rule); }
figcaption { color: var(--muted); font-size: 13.5px; margin-top: 5px; }
figcaption a { color: var(--accent); }
table { border-collapse: collapse; margin: 8px 0 16px; font-size: 13.5px; break-inside: avoid; }
th, td { border-bottom: 1px solid var(--rule); padding: 3px 9px; text-align: left; vertical-align: top; }
th { background: #f2f2f2; }
td.num { text-align: right; font-variant-numeric: tabular-nums; }
.drop { color: #b03000; font-weight: bold; }
.rise { color: #007050; font-weight: bold; }
.strip { display: flex; flex-wrap: wrap; gap: 10px; margin: 6px 0 16px; break-inside: avoid; }
.strip figure { margin: 0; width: 150px; }
.strip img { width: 150px; height: 150px; image-rendering: pixelated; border: 1px solid var(--rule); display: block; }
.strip figcaption { font-size: 12px; }
.failed img { border: 3px solid #d55e00; }
code { font-size: 13px; background: #f4f4f4; padding: 0 3px; }
@media print { body { max-width: none; font-size: 11pt; } nav { display: none; } h2 { break-after: avoid; } }
"#;

/// Checks, once the page has loaded, that every figure holds a drawn SVG and every image
/// decoded, and says so on `<body data-report-check>` (the browser test reads it back).
const CHECK_SCRIPT: &str = r#"
window.addEventListener("load", function () {
  var problems = [];
  var figures = document.querySelectorAll("figure[data-figure]");
  figures.forEach(function (f) {
    var svg = f.querySelector("svg");
    if (!svg || svg.getBoundingClientRect().width < 10 || svg.childElementCount === 0) {
      problems.push("figure " + f.dataset.figure + " has no drawing");
    } else {
      f.dataset.drawn = "yes";
    }
  });
  document.querySelectorAll("img").forEach(function (img, i) {
    if (!img.complete || img.naturalWidth === 0) { problems.push("image " + i + " did not decode"); }
  });
  document.body.dataset.figures = String(figures.length);
  document.body.dataset.reportCheck = problems.length === 0 ? "ok" : problems.join("; ");
});
"#;

/// The whole page.
pub fn page(input: &ReportInput, figures: &[Figure], out_dir: &Path) -> String {
    let mut h = String::with_capacity(1 << 20);
    let title = title(input);
    let _ = write!(
        h,
        "<!DOCTYPE html>\n<html lang=\"en\">\n<head>\n<meta charset=\"utf-8\">\n\
         <meta name=\"viewport\" content=\"width=device-width, initial-scale=1\">\n\
         <title>{}</title>\n<style>{STYLE}</style>\n</head>\n<body>\n",
        esc(&title)
    );
    let _ = write!(
        h,
        "<h1>{}</h1>\n<p class=\"lead\">{} run(s), {} trials in all. Written {} by {}.</p>\n",
        esc(&title),
        input.runs.len(),
        input
            .runs
            .iter()
            .map(|r| r.results.trials.len())
            .sum::<usize>(),
        esc(&input.generated_at),
        esc(&input.generated_by)
    );
    h.push_str(
        "<nav><a href=\"#success\">Success</a><a href=\"#goals\">Goals</a>\
         <a href=\"#force\">Force</a><a href=\"#safety\">Safety</a>\
         <a href=\"#frames\">Frames</a><a href=\"#provenance\">Provenance</a></nav>\n",
    );
    summary_table(&mut h, input);
    let sections = [
        ("success", "Success"),
        ("goals", "Where and how fast goals are reached"),
        ("force", "Contact force (ground truth)"),
        ("safety", "Safety monitor"),
    ];
    for (id, heading) in sections {
        let _ = writeln!(h, "<h2 id=\"{id}\">{heading}</h2>");
        for f in figures.iter().filter(|f| f.kind.section() == id) {
            figure(&mut h, f);
            if f.kind == Kind::Success {
                changes_table(&mut h, input);
            }
        }
        if id == "safety" {
            fault_tables(&mut h, input);
        }
    }
    frames(&mut h, input, out_dir);
    provenance(&mut h, input);
    let _ = write!(h, "<script>{CHECK_SCRIPT}</script>\n</body>\n</html>\n");
    h
}

fn title(input: &ReportInput) -> String {
    let mut names: Vec<&str> = input
        .runs
        .iter()
        .map(|r| r.results.scenario.as_str())
        .collect();
    names.dedup();
    let task = input.runs[0].results.task.name();
    format!("Sonotwin report: {task}, {}", names.join(" vs "))
}

fn figure(h: &mut String, f: &Figure) {
    let id = f.kind.id();
    // The figure's own title is drawn inside it; the SVG gets it as its accessible name.
    let svg = f.svg.replacen(
        "<svg ",
        &format!("<svg role=\"img\" aria-label=\"{}\" ", esc(&f.caption)),
        1,
    );
    let _ = write!(
        h,
        "<figure id=\"fig-{id}\" data-figure=\"{id}\">\n{svg}\n<figcaption>{} \
         <a href=\"figures/{id}.svg\">SVG</a> · <a href=\"figures/{id}.png\">PNG</a></figcaption>\n\
         </figure>\n",
        esc(&f.caption)
    );
}

fn pct(x: f64) -> String {
    format!("{:.1} %", x * 100.0)
}

fn summary_table(h: &mut String, input: &ReportInput) {
    let goals = &input.runs[0].results.goals;
    h.push_str("<table>\n<tr><th>run</th><th>trials</th>");
    for g in goals {
        let _ = write!(h, "<th>Goal {} ({})</th>", g.index + 1, esc(&g.name));
    }
    h.push_str("<th>max true force</th><th>hard-limit violations</th></tr>\n");
    for run in &input.runs {
        let r = &run.results;
        let partial = if r.partial.is_some() {
            " (partial)"
        } else {
            ""
        };
        let _ = write!(
            h,
            "<tr><td>{}{partial}</td><td class=\"num\">{}</td>",
            esc(&run.label),
            r.trials.len()
        );
        for g in &r.goals {
            let _ = write!(
                h,
                "<td class=\"num\">{} <small>[{:.2}, {:.2}]</small></td>",
                pct(g.success_rate),
                g.ci95[0],
                g.ci95[1]
            );
        }
        let max_true = r
            .safety_report
            .as_ref()
            .map_or(r.safety.max_force_n, |s| s.max_force_n);
        let _ = writeln!(
            h,
            "<td class=\"num\">{max_true:.2} N</td><td class=\"num\">{}</td></tr>",
            r.safety.hard_limit_violations
        );
    }
    h.push_str("</table>\n");
}

/// Each later run against the first, per goal, with `compare`'s statistics.
fn changes_table(h: &mut String, input: &ReportInput) {
    let Some((base, rest)) = input.runs.split_first() else {
        return;
    };
    if rest.is_empty() {
        return;
    }
    let _ = writeln!(
        h,
        "<table>\n<caption style=\"text-align:left\">Change of each run from <b>{}</b> \
         (Newcombe 95 % interval of the difference; <span class=\"drop\">drop</span> / \
         <span class=\"rise\">rise</span> where it excludes 0)</caption>\n<tr><th>run</th>\
         <th>goal</th><th>baseline</th><th>run</th><th>change</th><th>95 % interval</th></tr>",
        esc(&base.label)
    );
    for run in rest {
        for c in goal_changes(&base.results, &run.results) {
            let class = if c.significant_drop() {
                " class=\"drop\""
            } else if c.significant_rise() {
                " class=\"rise\""
            } else {
                ""
            };
            let _ = writeln!(
                h,
                "<tr><td>{}</td><td>Goal {} ({})</td><td class=\"num\">{}/{}</td>\
                 <td class=\"num\">{}/{}</td><td class=\"num\"{class}>{:+.1} pp</td>\
                 <td class=\"num\">[{:+.1}, {:+.1}] pp</td></tr>",
                esc(&run.label),
                c.goal,
                esc(&c.name),
                c.baseline[0],
                c.baseline[1],
                c.run[0],
                c.run[1],
                c.change * 100.0,
                c.change_ci95[0] * 100.0,
                c.change_ci95[1] * 100.0
            );
        }
    }
    h.push_str("</table>\n");
}

/// Per fault kind, for the runs that injected faults.
fn fault_tables(h: &mut String, input: &ReportInput) {
    for run in &input.runs {
        let Some(s) = run.results.safety_report.as_ref() else {
            continue;
        };
        if s.faults_injected == 0 {
            continue;
        }
        let _ = writeln!(
            h,
            "<table>\n<caption style=\"text-align:left\">Faults of <b>{}</b>, by kind: \
             {} injected, {} hazardous, {} detected, {} undetected</caption>\n<tr><th>kind</th>\
             <th>trials</th><th>hazardous</th><th>detected</th><th>pre-empted</th>\
             <th>undetected</th><th>max true force</th><th>detection p50 / p99</th></tr>",
            esc(&run.label),
            s.faults_injected,
            s.faults_hazardous,
            s.faults_detected,
            s.undetected_faults
        );
        for c in &s.by_class {
            let ms = |v: Option<f64>| v.map_or("-".to_string(), |x| format!("{:.0} ms", x * 1e3));
            let _ = writeln!(
                h,
                "<tr><td>{}</td><td class=\"num\">{}</td><td class=\"num\">{}</td>\
                 <td class=\"num\">{}</td><td class=\"num\">{}</td><td class=\"num\">{}</td>\
                 <td class=\"num\">{:.2} N</td><td class=\"num\">{} / {}</td></tr>",
                esc(&c.class),
                c.trials,
                c.hazardous,
                c.detected,
                c.preempted,
                c.undetected,
                c.max_force_n,
                ms(c.detection_latency_s.p50),
                ms(c.detection_latency_s.p99)
            );
        }
        h.push_str("</table>\n");
    }
}

/// The frame strips, and the recordings to open for the rest.
fn frames(h: &mut String, input: &ReportInput, out_dir: &Path) {
    h.push_str(
        "<h2 id=\"frames\">Frames</h2>\n<p class=\"lead\">The twin's B-mode image at the \
                start, at each goal reached and where a trial failed (red border), for the first \
                trials of each run.</p>\n",
    );
    let mut any = false;
    for run in &input.runs {
        for t in run.results.trials.iter().filter(|t| !t.frames.is_empty()) {
            any = true;
            let reached = t.goals.iter().filter(|g| g.reached).count();
            let _ = writeln!(
                h,
                "<h3>{}: trial {} ({}, {} of {} goals)</h3>\n<div class=\"strip\">",
                esc(&run.label),
                t.trial,
                esc(&t.subject),
                reached,
                t.goals.len()
            );
            for f in &t.frames {
                let failed = !f.reached && f.label.starts_with("end");
                let _ = writeln!(
                    h,
                    "<figure{}><img alt=\"{}\" src=\"data:image/png;base64,{}\">\
                     <figcaption>{} · {:.1} s</figcaption></figure>",
                    if failed { " class=\"failed\"" } else { "" },
                    esc(&f.label),
                    f.png_base64,
                    esc(&f.label),
                    f.time_s
                );
            }
            h.push_str("</div>\n");
        }
    }
    if !any {
        h.push_str("<p>These results hold no frames (written before frame strips, or link-fault trials that run through the driver).</p>\n");
    }
    for rrd in &input.recordings {
        let href = relative_href(rrd, out_dir);
        let _ = writeln!(
            h,
            "<p>Every trial is recorded in <a href=\"{}\">{}</a>: open it with \
             <code>rerun {}</code>.</p>",
            esc(&href),
            esc(&rrd.display().to_string()),
            esc(&rrd.display().to_string())
        );
    }
}

/// A link from the report's folder to `target` (relative when both are under one folder).
fn relative_href(target: &Path, out_dir: &Path) -> String {
    let abs = |p: &Path| std::path::absolute(p).unwrap_or_else(|_| p.to_path_buf());
    let (t, d) = (abs(target), abs(out_dir));
    let common = t
        .components()
        .zip(d.components())
        .take_while(|(a, b)| a == b)
        .count();
    if common == 0 {
        return format!("file://{}", t.display());
    }
    let ups = d.components().count() - common;
    let mut rel = std::path::PathBuf::new();
    for _ in 0..ups {
        rel.push("..");
    }
    for c in t.components().skip(common) {
        rel.push(c);
    }
    rel.display().to_string()
}

fn provenance(h: &mut String, input: &ReportInput) {
    let _ = writeln!(
        h,
        "<h2 id=\"provenance\">Provenance</h2>\n<p class=\"lead\">Rerun a row with its command to \
         get the same trials bit for bit (same scenario file, seed and build). Report written by \
         {} on {}.</p>\n<table>\n<tr><th>run</th><th>scenario</th><th>scenario hash</th>\
         <th>seed</th><th>trials</th><th>build</th><th>results</th><th>wall / simulated</th>\
         <th>rerun</th></tr>",
        esc(&input.generated_by),
        esc(&input.machine)
    );
    for run in &input.runs {
        let r = &run.results;
        let hash = r
            .scenario_hash
            .as_deref()
            .map_or("-", |s| &s[..s.len().min(12)]);
        let build = run
            .software_version
            .as_deref()
            .unwrap_or("unknown (not in the store)");
        let source = run.source.as_ref().map_or("-".to_string(), |p| {
            let id = run
                .store_id
                .map_or(String::new(), |i| format!(", store run #{i}"));
            format!("{}{id}", p.display())
        });
        let _ = writeln!(
            h,
            "<tr><td>{}</td><td>{}</td><td><code>{}</code></td><td class=\"num\">{}</td>\
             <td class=\"num\">{}</td><td>{}</td><td>{}</td><td class=\"num\">{:.1} s / {:.1} s</td>\
             <td><code>{}</code></td></tr>",
            esc(&run.label),
            esc(&r.scenario),
            esc(hash),
            r.seed,
            r.trials.len(),
            esc(build),
            esc(&source),
            r.wall_time_s,
            r.sim_time_s,
            esc(&rerun_command(run))
        );
    }
    h.push_str("</table>\n");
}

/// The command that reruns `run`'s trials; a `--baselines` row (its label is a policy, not its
/// scenario) is rerun by the table it came from.
fn rerun_command(run: &ReportRun) -> String {
    let r = &run.results;
    let base = format!(
        "sonotwin run scenarios/{}.toml --seed {} --trials {}",
        r.scenario,
        r.seed,
        r.trials.len()
    );
    if run.label == r.scenario || run.label.starts_with(&format!("{} [", r.scenario)) {
        base
    } else {
        format!("{base} --baselines (row \"{}\")", run.label)
    }
}
