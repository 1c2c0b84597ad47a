//! Studies and the residual gate: `ehva run` end to end on a tiny study (report files,
//! same bytes twice, chained stages), `ehva check` passing and failing, bad study files
//! (exit 2 naming file and key), a failed run that overwrites nothing, and a shipped study's
//! report in headless Chromium.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use crate::common::*;

fn s(p: &Path) -> String {
    p.display().to_string()
}

/// A tiny study: the 3-way valve fitted on two runs (the others held out), then the two
/// seed 000 Fig. 7 lift inputs simulated with the fitted valve.
fn tiny_study(dir: &Path, extra_fit_keys: &str) -> PathBuf {
    let flow = root().join("datasets/bench-flow-3way");
    let fig7 = root().join("datasets/seed000-fig7");
    let text = format!(
        r#"format = "ehva-study/1"
title = "Tiny study"
description = "Two flow runs, then the lift inputs with the fitted valve."

[[stage]]
id = "valve"
kind = "fit"
dataset = "{}"
runs = ["PA_4MPa", "AT_4MPa"]
figures = ["flow_characteristics", "residuals", "correlation", "profiles"]
{extra_fit_keys}

[[stage]]
id = "lift"
kind = "simulate"
dataset = "{}"
fix_from = "valve"
figures = ["lift_kinematics"]
"#,
        flow.display(),
        fig7.display()
    );
    let p = dir.join("tiny.toml");
    std::fs::write(&p, text).unwrap();
    p
}

fn files(dir: &Path) -> BTreeMap<String, Vec<u8>> {
    std::fs::read_dir(dir)
        .unwrap()
        .map(|e| {
            let e = e.unwrap();
            (
                e.file_name().to_string_lossy().into_owned(),
                std::fs::read(e.path()).unwrap(),
            )
        })
        .collect()
}

/// The `[[threshold]]` block `ehva run` prints.
fn threshold_block(out: &str) -> String {
    let i = out
        .find("\n[[threshold]]")
        .expect("a threshold block in the output");
    out[i + 1..].to_string()
}

#[test]
fn a_study_runs_end_to_end_and_gives_the_same_bytes_twice() {
    let d = tmp("study-run");
    let study = tiny_study(&d, "");
    let (a, b) = (d.join("a"), d.join("b"));
    let o = ehva(["run", &s(&study), "--out", &s(&a), "--quiet"]);
    assert_eq!(o.status.code(), Some(0), "{}{}", stdout(&o), stderr(&o));
    let out = stdout(&o);
    assert!(out.contains("study tiny: 2 stages"), "{out}");
    // the suggested thresholds: every run (training and held out) of the fit stage
    assert_eq!(
        threshold_block(&out).matches("[[threshold]]").count(),
        10,
        "{out}"
    );

    let fa = files(&a);
    for f in ["index.html", "summary.md", "results.json", "manifest.json"] {
        assert!(fa.contains_key(f), "{f} missing: {:?}", fa.keys());
    }
    let svgs: Vec<&String> = fa.keys().filter(|k| k.ends_with(".svg")).collect();
    assert_eq!(svgs.len(), 5, "{svgs:?}");
    let html = String::from_utf8(fa["index.html"].clone()).unwrap();
    assert_eq!(html.matches("<svg").count(), 5);
    assert!(!html.contains("https://") && !html.contains("<script") && !html.contains("<link"));
    for w in [
        "95 % interval",
        "Residual RMS per run",
        "held out",
        "Residual gate",
        "Lift metrics",
    ] {
        assert!(html.contains(w), "`{w}` missing in index.html");
    }
    let md = String::from_utf8(fa["summary.md"].clone()).unwrap();
    assert!(md.contains("](valve-flow-characteristics.svg)"), "{md}");

    // results.json: the fit, the chained simulation used the fitted valve
    let r: serde_json::Value = serde_json::from_slice(&fa["results.json"]).unwrap();
    assert_eq!(r["format"], "ehva-study-results/1");
    let fit = &r["stages"][0]["result"]["fit"];
    assert_eq!(fit["converged"], true);
    assert_eq!(fit["runs"]["PA_2MPa"]["training"], false);
    let sim = &r["stages"][1]["result"];
    assert_eq!(sim["fixed"]["x0S"], fit["parameters"]["x0S"]);
    assert_eq!(sim["fixed_from"]["K_QT"], "stage valve");
    assert!(
        sim["runs"]["p10_modeA_overlap"]["closing_time_s"]
            .as_f64()
            .unwrap()
            > 0.0
    );

    // same command, same bytes
    let o = ehva(["run", &s(&study), "--out", &s(&b), "--quiet"]);
    assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
    let fb = files(&b);
    assert_eq!(fa.keys().collect::<Vec<_>>(), fb.keys().collect::<Vec<_>>());
    for (k, v) in &fa {
        assert!(v == &fb[k], "{k} differs between two runs");
    }
}

#[test]
fn check_passes_within_thresholds_and_fails_naming_study_run_channel_and_margin() {
    let d = tmp("study-check");
    let study = tiny_study(&d, "profiles = false");
    let o = ehva(["run", &s(&study), "--out", &s(&d.join("r")), "--quiet"]);
    assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
    let block = threshold_block(&stdout(&o));
    let base = std::fs::read_to_string(&study).unwrap();
    std::fs::write(&study, format!("{base}\n{block}")).unwrap();

    let o = ehva(["check", &s(&study), "--quiet"]);
    assert_eq!(o.status.code(), Some(0), "{}{}", stdout(&o), stderr(&o));
    let out = stdout(&o);
    assert_eq!(
        out.lines().filter(|l| l.starts_with("ok   tiny:")).count(),
        10,
        "{out}"
    );
    assert!(
        out.contains("check: 10 thresholds in 1 studies, 0 exceeded"),
        "{out}"
    );

    // a threshold below the RMS this fit measures (measured and limit halved, so the file
    // stays consistent): exit 1 naming study, run, channel and margin
    let t: toml::Table = std::fs::read_to_string(&study).unwrap().parse().unwrap();
    let th = &t["threshold"].as_array().unwrap()[3];
    let (run, m, l) = (
        th["run"].as_str().unwrap().to_string(),
        th["measured_rms"].as_float().unwrap(),
        th["limit"].as_float().unwrap(),
    );
    let text = std::fs::read_to_string(&study).unwrap();
    let old = format!("run = \"{run}\"\nchannel = \"q_m3s\"\nmeasured_rms = {m:.3e}\nmargin = 0.1\nlimit = {l:.3e}");
    assert!(text.contains(&old), "{old}");
    let new = format!(
        "run = \"{run}\"\nchannel = \"q_m3s\"\nmeasured_rms = {:.3e}\nmargin = 0.1\nlimit = {:.3e}",
        m / 2.0,
        m / 2.0 * 1.1
    );
    std::fs::write(&study, text.replace(&old, &new)).unwrap();
    let o = ehva(["check", &s(&study), "--quiet"]);
    assert_eq!(o.status.code(), Some(1), "{}{}", stdout(&o), stderr(&o));
    let out = stdout(&o);
    let fail: Vec<&str> = out.lines().filter(|l| l.starts_with("FAIL")).collect();
    assert_eq!(fail.len(), 1, "{out}");
    for w in [
        "tiny",
        "stage valve",
        &format!("run {run}"),
        "channel q_m3s",
        "margin 10 %",
        "exceeds",
    ] {
        assert!(fail[0].contains(w), "`{w}` missing in {}", fail[0]);
    }
    assert!(out.contains("1 exceeded"), "{out}");
}

#[test]
fn a_bad_study_file_exits_2_naming_file_and_key() {
    let d = tmp("study-bad");
    let study = tiny_study(&d, "profils = false");
    let out = d.join("r");
    let runs = vec!["run".to_string(), s(&study), "--out".into(), s(&out)];
    let checks = vec!["check".to_string(), s(&study)];
    for args in [runs, checks] {
        let cmd = args[0].clone();
        let o = ehva(&args);
        assert_eq!(
            o.status.code(),
            Some(2),
            "{cmd}: {}{}",
            stdout(&o),
            stderr(&o)
        );
        let e = stderr(&o);
        assert!(
            e.contains("tiny.toml") && e.contains("stage[0].profils"),
            "{cmd}: {e}"
        );
    }
    assert!(!out.exists(), "nothing written");

    // checked against the dataset before anything runs: a run that does not exist
    let study = tiny_study(&d, "lift_runs = []");
    let text = std::fs::read_to_string(&study)
        .unwrap()
        .replace("\"AT_4MPa\"", "\"AT_9MPa\"");
    std::fs::write(&study, text).unwrap();
    let o = ehva(["run", &s(&study), "--out", &s(&out)]);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    let e = stderr(&o);
    assert!(
        e.contains("stage[0].runs[1]") && e.contains("AT_9MPa"),
        "{e}"
    );

    // a hand-set limit that is not measured * (1 + margin)
    let study = tiny_study(&d, "");
    let text = std::fs::read_to_string(&study).unwrap()
        + "\n[[threshold]]\nstage = \"valve\"\nrun = \"PA_4MPa\"\nchannel = \"q_m3s\"\nmeasured_rms = 1.0e-7\nmargin = 0.1\nlimit = 5.0e-7\n";
    std::fs::write(&study, text).unwrap();
    let o = ehva(["check", &s(&study)]);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(stderr(&o).contains("threshold[0].limit"), "{}", stderr(&o));
    assert!(!out.exists(), "nothing written");
}

#[test]
fn a_failed_run_overwrites_nothing() {
    let d = tmp("study-fail");
    let study = tiny_study(&d, "profiles = false");
    let out = d.join("r");
    let o = ehva(["run", &s(&study), "--out", &s(&out), "--quiet"]);
    assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
    let before = files(&out);
    // one LM iteration cannot converge: the fit fails (exit 1) and the report stays
    let study = tiny_study(&d, "profiles = false\nmax_iterations = 1");
    let o = ehva(["run", &s(&study), "--out", &s(&out), "--quiet"]);
    assert_eq!(o.status.code(), Some(1), "{}{}", stdout(&o), stderr(&o));
    assert!(stderr(&o).contains("did not converge"), "{}", stderr(&o));
    assert_eq!(files(&out), before, "the earlier report is untouched");
    let leftovers: Vec<_> = std::fs::read_dir(&d)
        .unwrap()
        .filter_map(|e| e.ok())
        .filter(|e| e.file_name().to_string_lossy().starts_with('.'))
        .collect();
    assert!(leftovers.is_empty(), "no staging folders left");
    // an output path that is not ehva's is refused before the stages run (exit 2)
    let foreign = d.join("notes.txt");
    std::fs::write(&foreign, "mine").unwrap();
    let o = ehva(["run", &s(&study), "--out", &s(&foreign)]);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(stderr(&o).contains("refusing to replace"), "{}", stderr(&o));
    assert!(!stderr(&o).contains("done in"), "refused before the work");
    assert_eq!(std::fs::read_to_string(&foreign).unwrap(), "mine");
}

#[test]
fn shipped_studies_parse_and_check_refuses_a_folder_without_studies() {
    // every shipped study is a valid file whose stages' datasets exist (parsing and the
    // dataset checks run before any fit; a wrong key would exit 2 here)
    let dir = root().join("experiments");
    let studies: Vec<PathBuf> = std::fs::read_dir(&dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|x| x == "toml"))
        .collect();
    assert!(studies.len() >= 5, "{studies:?}");
    for p in &studies {
        let text = std::fs::read_to_string(p).unwrap();
        let t: toml::Table = text.parse().unwrap();
        // a staged study, or a design study that `ehva run` hands to `ehva design`
        assert!(
            matches!(
                t["format"].as_str(),
                Some("ehva-study/1") | Some("ehva-design/1")
            ),
            "{}",
            p.display()
        );
        let name = p.file_stem().unwrap().to_string_lossy().into_owned();
        assert!(
            root()
                .join("reports")
                .join(&name)
                .join("index.html")
                .exists(),
            "reports/{name}/index.html is committed"
        );
    }
    let empty = tmp("study-empty");
    let o = ehva(["check", &s(&empty)]);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(stderr(&o).contains("no study files"), "{}", stderr(&o));
}

#[test]
fn a_shipped_study_report_renders_in_headless_chromium() {
    use crate::browser::support::{browser_paths, Driver};
    let (chromium, driver) = browser_paths();
    if !chromium.exists() || !driver.exists() {
        let msg = format!(
            "study browser test skipped: {} or {} missing",
            chromium.display(),
            driver.display()
        );
        if std::env::var("EHVA_REQUIRE_BROWSER").as_deref() == Ok("1") {
            panic!("{msg}, and EHVA_REQUIRE_BROWSER=1");
        }
        eprintln!("{msg}");
        return;
    }
    let base = Path::new(env!("CARGO_TARGET_TMPDIR")).join("ehva-study-browser");
    let _ = std::fs::remove_dir_all(&base);
    let report = base.join("seed000-fig6");
    let profile = base.join("profile");
    std::fs::create_dir_all(&profile).unwrap();
    let o = ehva([
        "run",
        "experiments/seed000-fig6.toml",
        "--out",
        &s(&report),
        "--quiet",
    ]);
    assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
    let n_svg = std::fs::read_dir(&report)
        .unwrap()
        .filter(|e| {
            e.as_ref()
                .unwrap()
                .path()
                .extension()
                .is_some_and(|x| x == "svg")
        })
        .count();
    assert!(n_svg >= 4, "{n_svg} figures");
    let index = report.join("index.html").canonicalize().unwrap();
    let d = Driver::start(&chromium, &driver, &profile).expect("start chromedriver");
    d.navigate(&format!("file://{}", index.display()))
        .expect("load");
    let page = d
        .execute(
            r#"return {
  ready: document.readyState, title: document.title,
  resources: performance.getEntriesByType('resource').map(e => e.name),
  figures: Array.from(document.querySelectorAll('figure')).map(f => {
    const s = f.querySelector('svg');
    if (!s) return { id: f.id, svg: false };
    const r = s.getBoundingClientRect(), b = s.getBBox();
    return { id: f.id, svg: true, w: r.width, h: r.height, bbw: b.width, bbh: b.height,
             shapes: s.querySelectorAll('polyline,circle,rect,line,polygon,path').length,
             texts: s.querySelectorAll('text').length };
  }),
};"#,
        )
        .expect("inspect");
    let log = d.browser_log().expect("browser log");
    drop(d);
    let _ = std::fs::remove_dir_all(&profile);
    assert_eq!(page["ready"], "complete");
    assert!(
        page["title"]
            .as_str()
            .unwrap()
            .starts_with("Seed 000 Fig. 6"),
        "{}",
        page["title"]
    );
    let figs = page["figures"].as_array().unwrap();
    assert_eq!(
        figs.len(),
        n_svg,
        "every figure of the folder is on the page"
    );
    for f in figs {
        let id = f["id"].as_str().unwrap_or("?");
        assert_eq!(f["svg"], true, "{id}");
        let n = |k: &str| f[k].as_f64().unwrap_or(0.0);
        assert!(
            n("w") > 300.0 && n("h") > 200.0,
            "{id}: laid out at {}x{}",
            n("w"),
            n("h")
        );
        assert!(n("bbw") > 100.0 && n("bbh") > 100.0, "{id}: drawn content");
        assert!(
            n("shapes") >= 5.0 && n("texts") >= 5.0,
            "{id}: shapes and text"
        );
    }
    assert_eq!(page["resources"], serde_json::json!([]), "nothing fetched");
    let severe: Vec<&serde_json::Value> = log.iter().filter(|e| e["level"] == "SEVERE").collect();
    assert!(severe.is_empty(), "console errors: {severe:?}");
}
