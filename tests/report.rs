//! The campaign report end to end: `sonotwin run --report` and `sonotwin report` write a
//! self-contained page whose figures a real browser (headless Chromium) loads without a console
//! message and finds drawn; a two-run comparison gets its change table and its trend from the
//! results store; bad input is refused naming the file, with nothing half-written left.
//!
//! Where Chromium is not installed the browser checks say SKIPPED, unless
//! `SONOTWIN_REQUIRE_CHROMIUM=1` (set by `.ci/run`, whose set-up installs it), where they fail.

mod cli_support;

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use cli_support::{sonotwin, succeeds as ok, text};

const CAROTID: &str = "scenarios/carotid.toml";
const THYROID: &str = "scenarios/thyroid.toml";

/// Every figure the page must hold, by id (`report::figures::Kind::id`).
const FIGURES: [&str; 12] = [
    "success",
    "trend",
    "steps-to-goal",
    "time-to-goal",
    "subjects",
    "start-offset",
    "force-max-p99",
    "force-histogram",
    "time-above-warn",
    "force-traces",
    "safety-events",
    "reaction-detection",
];

/// `sonotwin run` of the carotid expert with `trials` trials, results to `out`, then `extra`.
fn carotid_args<'a>(trials: &'a str, out: &'a Path, extra: &[&'a str]) -> Vec<&'a str> {
    let mut args = vec![
        "run",
        CAROTID,
        "--quiet",
        "--trials",
        trials,
        "--out",
        s(out),
    ];
    args.extend_from_slice(extra);
    args
}

/// The command fails; its stderr.
fn fails(args: &[&str]) -> String {
    let out = sonotwin(args);
    assert!(
        !out.status.success(),
        "sonotwin {args:?} should have failed:\n{}",
        text(&out.stdout)
    );
    text(&out.stderr)
}

fn s(p: &Path) -> &str {
    p.to_str().expect("utf-8 path")
}

/// Checks the files of a report folder: the page, and each figure as SVG and PNG.
fn check_files(dir: &Path) -> String {
    let page = std::fs::read_to_string(dir.join("index.html")).expect("index.html");
    for id in FIGURES {
        assert!(
            page.contains(&format!("data-figure=\"{id}\"")),
            "figure {id} missing from the page"
        );
        let svg = std::fs::read_to_string(dir.join(format!("figures/{id}.svg"))).expect("svg");
        assert!(svg.starts_with("<svg"), "{id}.svg is not an SVG");
        let png = std::fs::read(dir.join(format!("figures/{id}.png"))).expect("png");
        assert_eq!(&png[..8], b"\x89PNG\r\n\x1a\n", "{id}.png is not a PNG");
    }
    // Offline: nothing is fetched from anywhere.
    for remote in ["http://", "https://", "src=\"//"] {
        let hits: Vec<&str> = page
            .lines()
            .filter(|l| l.contains(remote) && !l.contains("xmlns"))
            .collect();
        assert!(hits.is_empty(), "the page refers to {remote}: {hits:?}");
    }
    page
}

/// The browser to test with: Debian's `chromium`, or another Chromium on the PATH.
fn chromium() -> Option<PathBuf> {
    let path = std::env::var_os("PATH")?;
    ["chromium", "chromium-browser", "google-chrome"]
        .iter()
        .flat_map(|name| std::env::split_paths(&path).map(move |d| d.join(name)))
        .find(|p| p.is_file())
}

/// `Some(browser)`, or `None` after saying SKIPPED (a failure where Chromium is required).
fn browser_or_skip() -> Option<PathBuf> {
    let found = chromium();
    if found.is_none() {
        let msg = "SKIPPED: no Chromium on the PATH (apt-get install chromium)";
        if std::env::var("SONOTWIN_REQUIRE_CHROMIUM").as_deref() == Ok("1") {
            panic!("{msg}; SONOTWIN_REQUIRE_CHROMIUM=1: failing instead of skipping");
        }
        eprintln!("{msg}");
    }
    found
}

/// What the browser made of a page: the DOM after its load event, and the console messages.
struct Loaded {
    dom: String,
    console: Vec<String>,
}

/// Loads `page` in headless Chromium (its own profile folder, a time limit) and returns the DOM
/// after load and every console message it logged.
fn load(browser: &Path, page: &Path, profile: &Path) -> Loaded {
    let url = format!(
        "file://{}",
        std::path::absolute(page).expect("absolute").display()
    );
    let out: Output = Command::new("timeout")
        .arg("120")
        .arg(browser)
        .args([
            "--headless",
            "--no-sandbox",
            "--disable-gpu",
            "--no-first-run",
            "--disable-extensions",
            "--enable-logging=stderr",
            "--v=0",
            "--window-size=1100,900",
            &format!("--user-data-dir={}", profile.display()),
            "--dump-dom",
            &url,
        ])
        .output()
        .expect("chromium runs");
    assert!(
        out.status.success(),
        "chromium failed on {url}: {}",
        text(&out.stderr)
    );
    Loaded {
        dom: text(&out.stdout),
        console: text(&out.stderr)
            .lines()
            .filter(|l| l.contains(":CONSOLE"))
            .map(str::to_string)
            .collect(),
    }
}

/// The page loaded clean: no console message, its own check passed, every figure drawn.
fn check_in_browser(browser: &Path, dir: &Path, profile: &Path) {
    let loaded = load(browser, &dir.join("index.html"), profile);
    assert!(
        loaded.console.is_empty(),
        "console messages: {:?}",
        loaded.console
    );
    assert!(
        loaded.dom.contains("data-report-check=\"ok\""),
        "the page's own check failed: {}",
        loaded
            .dom
            .lines()
            .find(|l| l.contains("<body"))
            .unwrap_or("(no body)")
    );
    assert!(loaded
        .dom
        .contains(&format!("data-figures=\"{}\"", FIGURES.len())));
    for id in FIGURES {
        let tag = format!("data-figure=\"{id}\" data-drawn=\"yes\"");
        assert!(
            loaded.dom.contains(&tag),
            "figure {id} not drawn in the browser"
        );
    }
}

#[test]
fn a_campaign_report_and_a_two_run_comparison_open_clean_in_a_browser() {
    let dir = tempfile::tempdir().unwrap();
    let a = dir.path().join("a.json");
    let b = dir.path().join("b.json");
    let rep = dir.path().join("report");
    let run_out = ok(&carotid_args(
        "6",
        &a,
        &["--seed", "17", "--report", s(&rep)],
    ));
    assert!(
        run_out.contains(&format!("report: {}", rep.join("index.html").display())),
        "{run_out}"
    );
    let page = check_files(&rep);
    // The frame strip of the first trials is in the page, as decodable images.
    assert!(page.contains("data:image/png;base64,"), "no frame strip");
    assert!(page.contains("goal 1 reached"), "no goal frame");
    // Provenance: the build that ran it and its run in the store beside --out.
    assert!(
        page.contains("store run #1"),
        "no store id in the provenance"
    );
    assert!(page.contains(env!("CARGO_PKG_VERSION")));
    // One run: nothing to compare, no trend yet.
    assert!(!page.contains("Change of each run from"));
    assert!(page.contains("one stored run of this scenario so far"));

    ok(&carotid_args("6", &b, &["--seed", "18"]));
    let cmp = dir.path().join("compare");
    ok(&["report", s(&a), s(&b), "--out", s(&cmp)]);
    let page = check_files(&cmp);
    assert!(page.contains("Change of each run from"), "no change table");
    // The trend comes from the store beside the results: both runs, drawn (not the note).
    let trend = std::fs::read_to_string(cmp.join("figures/trend.svg")).unwrap();
    assert!(!trend.contains("stored run of this scenario so far") && !trend.contains("no stored"));
    assert!(
        trend.contains("#1") && trend.contains("#2"),
        "trend lacks the stored runs"
    );
    // A report folder is replaced whole by a later report (and only a report folder is).
    ok(&["report", s(&b), "--out", s(&cmp)]);
    let again = std::fs::read_to_string(cmp.join("index.html")).unwrap();
    assert!(!again.contains("Change of each run from"));
    let leftovers: Vec<_> = std::fs::read_dir(dir.path())
        .unwrap()
        .flatten()
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .filter(|n| n.starts_with('.'))
        .collect();
    assert!(leftovers.is_empty(), "staging folders left: {leftovers:?}");

    let Some(browser) = browser_or_skip() else {
        return;
    };
    let profile = tempfile::tempdir().unwrap();
    check_in_browser(&browser, &rep, profile.path());
    ok(&["report", s(&a), s(&b), "--out", s(&cmp)]);
    check_in_browser(&browser, &cmp, profile.path());
}

#[test]
fn the_browser_check_can_fail() {
    let Some(browser) = browser_or_skip() else {
        return;
    };
    let dir = tempfile::tempdir().unwrap();
    let page = dir.path().join("index.html");
    // A page with a console error and an image that does not decode, through the same check
    // script a report carries.
    std::fs::write(
        &page,
        "<!DOCTYPE html><html><body><figure data-figure=\"x\"></figure>\
         <img src=\"data:image/png;base64,AAAA\"><script>console.error('planted');</script>\
         <script>window.addEventListener('load', function () {\
         var bad = [];\
         document.querySelectorAll('figure[data-figure]').forEach(function (f) {\
           if (!f.querySelector('svg')) { bad.push('figure ' + f.dataset.figure); } });\
         document.querySelectorAll('img').forEach(function (i) {\
           if (!i.complete || i.naturalWidth === 0) { bad.push('image'); } });\
         document.body.dataset.reportCheck = bad.length ? bad.join('; ') : 'ok'; });</script>\
         </body></html>",
    )
    .unwrap();
    let profile = tempfile::tempdir().unwrap();
    let loaded = load(&browser, &page, profile.path());
    assert!(
        loaded.console.iter().any(|l| l.contains("planted")),
        "{:?}",
        loaded.console
    );
    assert!(
        loaded.dom.contains("data-report-check=\"figure x; image\""),
        "{}",
        loaded.dom
    );
}

#[test]
fn bad_input_is_refused_naming_the_file_and_nothing_is_left_half_written() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let good = d.join("good.json");
    ok(&carotid_args("2", &good, &["--no-store"]));
    let text_of_good = std::fs::read_to_string(&good).unwrap();
    let out = d.join("rep");
    let nothing_left = || {
        assert!(!out.exists(), "a refused report left {}", out.display());
        let staging: Vec<_> = std::fs::read_dir(d)
            .unwrap()
            .flatten()
            .filter(|e| e.file_name().to_string_lossy().starts_with('.'))
            .collect();
        assert!(staging.is_empty(), "staging left: {staging:?}");
    };

    // A truncated file.
    let cut = d.join("cut.json");
    std::fs::write(&cut, &text_of_good[..text_of_good.len() / 2]).unwrap();
    let e = fails(&["report", s(&cut), "--out", s(&out)]);
    assert!(e.contains("cut.json") && e.contains("truncated"), "{e}");
    nothing_left();

    // Another version of the results format.
    let v99 = d.join("v99.json");
    let mut value: serde_json::Value = serde_json::from_str(&text_of_good).unwrap();
    value["schema_version"] = 99.into();
    std::fs::write(&v99, value.to_string()).unwrap();
    let e = fails(&["report", s(&good), s(&v99), "--out", s(&out)]);
    assert!(e.contains("v99.json") && e.contains("version 99"), "{e}");
    nothing_left();

    // Runs of different tasks.
    let thyroid = d.join("thyroid.json");
    ok(&[
        "run",
        THYROID,
        "--quiet",
        "--trials",
        "1",
        "--out",
        s(&thyroid),
        "--no-store",
    ]);
    let e = fails(&["report", s(&good), s(&thyroid), "--out", s(&out)]);
    assert!(
        e.contains("different tasks") && e.contains("thyroid.json"),
        "{e}"
    );
    nothing_left();

    // One shard of a campaign.
    let part = d.join("part.json");
    ok(&carotid_args("2", &part, &["--shard", "0/2"]));
    let e = fails(&["report", s(&part), "--out", s(&out)]);
    assert!(e.contains("part.json") && e.contains("merge"), "{e}");
    nothing_left();

    // A folder of the user's that is not a report: refused, their file untouched; and a
    // campaign asked to report there is refused before its first trial.
    let mine = d.join("mine");
    std::fs::create_dir(&mine).unwrap();
    std::fs::write(mine.join("notes.txt"), "keep me").unwrap();
    let e = fails(&["report", s(&good), "--out", s(&mine)]);
    assert!(e.contains("not a Sonotwin report"), "{e}");
    let fresh = d.join("fresh.json");
    let e = fails(&carotid_args("2", &fresh, &["--report", s(&mine)]));
    assert!(e.contains("not a Sonotwin report"), "{e}");
    assert!(
        !fresh.exists(),
        "the campaign ran before the folder was checked"
    );
    assert_eq!(
        std::fs::read_to_string(mine.join("notes.txt")).unwrap(),
        "keep me"
    );
    assert_eq!(std::fs::read_dir(&mine).unwrap().count(), 1);
}

#[test]
fn a_fault_campaign_reports_its_faults_by_kind_and_its_reaction_times() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("faults.json");
    let rep = dir.path().join("report");
    ok(&[
        "run",
        "scenarios/safety_mixed.toml",
        "--quiet",
        "--trials",
        "8",
        "--out",
        s(&out),
        "--no-store",
    ]);
    // Written by the campaign, read back by the report (events without a reading included).
    ok(&["report", s(&out), "--out", s(&rep)]);
    let page = check_files(&rep);
    assert!(page.contains("Faults of"), "no per-kind fault table");
    let reaction = std::fs::read_to_string(rep.join("figures/reaction-detection.svg")).unwrap();
    assert!(
        !reaction.contains("nothing to time"),
        "no reaction or detection drawn"
    );
    let events = std::fs::read_to_string(rep.join("figures/safety-events.svg")).unwrap();
    assert!(!events.contains("no safety event"), "no events drawn");
}
