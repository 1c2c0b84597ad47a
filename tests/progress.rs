//! Progress on stderr off a terminal (the tests' pipes): plain lines that name each stage once,
//! open and close every stage, carry no carriage returns or escapes, stay off stdout, and
//! vanish with --quiet.

use std::collections::BTreeMap;

use crate::common::*;

/// The lines of each stage whose label begins with `prefix`, by stage name (the text between
/// `prefix` and the stage's last `": "`); plain start lines end in ` ...`.
fn stages<'a>(err: &'a str, prefix: &str) -> BTreeMap<String, Vec<&'a str>> {
    let mut out: BTreeMap<String, Vec<&str>> = BTreeMap::new();
    for l in err.lines().filter(|l| l.starts_with(prefix)) {
        let name = match l.rfind(": ") {
            Some(i) => &l[prefix.len()..i],
            None => l[prefix.len()..].trim_end_matches(" ..."),
        };
        out.entry(name.to_string()).or_default().push(l);
    }
    out
}

/// No redrawn bars off a terminal: no carriage return, no escape sequence.
fn assert_plain(err: &str) {
    assert!(!err.contains('\r'), "carriage return in\n{err:?}");
    assert!(!err.contains('\x1b'), "escape sequence in\n{err:?}");
}

/// Every stage opens (`0/N` or ` ...`) and closes (`... in X s`) once, with few lines between.
fn assert_opened_and_closed(name: &str, lines: &[&str]) {
    let (first, last) = (lines[0], lines[lines.len() - 1]);
    assert!(
        last.contains(" in ") && last.ends_with(" s"),
        "`{name}` closes with {last:?}"
    );
    match first.split_once(": 0/") {
        Some((_, total)) => assert!(
            last.contains(&format!(": {total}/{total} in ")),
            "`{name}`: {last:?} after {first:?}"
        ),
        None => assert!(first.ends_with(" ..."), "`{name}` opens with {first:?}"),
    }
    assert!(lines.len() <= 12, "`{name}`: too many lines {lines:#?}");
}

#[test]
fn fit_progress_off_a_terminal_names_each_stage_once() {
    let d = tmp("progress-fit");
    let out = d.join("valve.toml");
    let o = ehva([
        "fit",
        "datasets/bench-flow-3way",
        "--out",
        out.to_str().unwrap(),
    ]);
    let err = stderr(&o);
    assert_eq!(o.status.code(), Some(0), "{}{err}", stdout(&o));
    assert_plain(&err);
    assert!(!err.contains("fit: fit:"), "doubled label in\n{err}");
    let st = stages(&err, "fit: ");
    assert!(
        st.keys().any(|k| k.starts_with("multi-start"))
            && st.contains_key("profile likelihoods, parameters"),
        "the stages say what is done: {:?}",
        st.keys()
    );
    for (name, lines) in &st {
        assert!(!name.contains("fit:"), "label repeated in {name:?}");
        assert_opened_and_closed(name, lines);
    }
    let report = stdout(&o);
    // (the report itself may say "LM iterations": its multi-start line counts them)
    assert!(
        !report.lines().any(|l| l.starts_with("fit: ")),
        "progress stays off stdout"
    );

    let o = ehva([
        "fit",
        "datasets/bench-flow-3way",
        "--quiet",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
    assert_eq!(stdout(&o), report, "progress changes nothing on stdout");
    assert!(
        stages(&stderr(&o), "fit: ").is_empty() && !stderr(&o).contains("elapsed"),
        "--quiet: {}",
        stderr(&o)
    );
}

#[test]
fn diagnosis_and_simulation_progress_are_plain_lines() {
    let o = ehva(["diagnose", "datasets/bench-flow-3way"]);
    let err = stderr(&o);
    assert_eq!(o.status.code(), Some(0), "{err}");
    assert_plain(&err);
    let steps: Vec<&str> = err
        .lines()
        .filter(|l| l.starts_with("diagnose ["))
        .collect();
    assert!(
        steps.iter().any(|l| l.contains("baseline fit"))
            && steps.iter().any(|l| l.contains("screening"))
            && steps.iter().any(|l| l.contains("detectability")),
        "{err}"
    );
    let o = ehva(["diagnose", "datasets/bench-flow-3way", "--quiet"]);
    assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
    assert!(
        !stderr(&o).contains("diagnose ["),
        "--quiet: {}",
        stderr(&o)
    );

    let d = tmp("progress-simulate");
    let o = ehva([
        "simulate",
        "datasets/seed000-fig7",
        "--out",
        d.join("sim").to_str().unwrap(),
    ]);
    let err = stderr(&o);
    assert_eq!(o.status.code(), Some(0), "{err}");
    assert_plain(&err);
    let st = stages(&err, "simulate runs");
    assert_eq!(st.len(), 1, "{err}");
    for (name, lines) in &st {
        assert_opened_and_closed(name, lines);
    }
}
