//! The HTML page of `ehva design --report`: the designed commands, lift, velocity and chamber
//! pressure against modes A and B with the 95 % band, the trade-off against the closing-time
//! limit and the uncertainty the design tolerates.

use crate::Result;

use ehva_data::Dataset;
use ehva_design::assess::{Assessment, Band, Trace};
use ehva_report::{Axis, Cell, Color, Figure, HtmlReport, Panel, RefLine, Series, Table, Unit};

use super::{DesignConfig, RunDesign};

fn fmt(v: Option<f64>, scale: f64, prec: usize) -> String {
    v.map_or("-".into(), |x| format!("{:.*}", prec, x * scale))
}

fn band_text(b: &Band, scale: f64, prec: usize) -> String {
    format!(
        "{} [{}, {}]",
        fmt(b.nominal, scale, prec),
        fmt(b.p2_5, scale, prec),
        fmt(b.p97_5, scale, prec)
    )
}

/// The runs with their own design (runs sharing an operating point appear once).
fn distinct(designs: &[RunDesign]) -> Vec<&RunDesign> {
    let mut out: Vec<&RunDesign> = Vec::new();
    for d in designs {
        if !out.iter().any(|o| {
            o.robust.command == d.robust.command
                && o.case.opening == d.case.opening
                && o.case.supply_pressure_pa == d.case.supply_pressure_pa
                && o.case.spring_preload_n == d.case.spring_preload_n
        }) {
            out.push(d);
        }
    }
    out
}

fn op_title(d: &RunDesign) -> String {
    format!(
        "{:.0} MPa, {:.0} N ({})",
        d.case.supply_pressure_pa / 1e6,
        d.case.spring_preload_n.unwrap_or(f64::NAN),
        d.case.id
    )
}

/// Samples of a trace inside `[t0, t1]`, scaled by `f`.
fn window(tr: &Trace, f: &dyn Fn(&Trace) -> &Vec<f64>, t0: f64, t1: f64) -> (Vec<f64>, Vec<f64>) {
    tr.t_s
        .iter()
        .zip(f(tr))
        .filter(|(t, _)| **t >= t0 && **t <= t1)
        .map(|(t, y)| (*t, *y))
        .unzip()
}

fn commands_figure(ds: &[&RunDesign], t_max: f64) -> Result<String> {
    let panels = ds
        .iter()
        .map(|d| {
            let tc = d.case.t_close();
            let (t0, t1) = (tc - 1e-3, tc + t_max + 3e-3);
            let n = &d.judged.nominal;
            let (x, y) = window(n, &|t| &t.u_v, t0, t1);
            let (xn, yn) = window(&d.judged_nominal.nominal, &|t| &t.u_v, t0, t1);
            Panel::new(op_title(d), Axis::time_ms(), Axis::voltage())
                .with_series(Series::line("robust design", x, y).with_color(Color::Palette(0)))
                .with_series(Series::dashed("nominal design", xn, yn).with_color(Color::Palette(3)))
                .with_vline(RefLine::new(tc, "closing edge").with_color(Color::REFERENCE))
                .with_vline(
                    RefLine::new(tc + t_max, "closing-time limit").with_color(Color::REFERENCE),
                )
        })
        .collect();
    Ok(Figure::new(
        "Designed closing commands (zero-order hold on the sample grid)",
        panels,
        2,
    )
    .render()?)
}

/// Lift, velocity and chamber pressure of one operating point: the robust design with its
/// 95 % band (dashed), modes A and B.
fn traces_figure(d: &RunDesign, t_max: f64) -> Result<String> {
    let tc = d.case.t_close();
    let (t0, t1) = (tc - 0.5e-3, tc + t_max + 6e-3);
    type Pick = fn(&Trace) -> &Vec<f64>;
    let chans: [(&str, Axis, Pick); 3] = [
        ("lift", Axis::lift_mm(), |t| &t.y_m),
        ("velocity", Axis::velocity(), |t| &t.v_m_s),
        ("chamber pressure", Axis::new("p_A", Unit::mpa()), |t| {
            &t.pa_pa
        }),
    ];
    let mut panels = Vec::new();
    for (name, axis, f) in chans {
        let s = |label: &str, a: &Trace, c: usize, dashed: bool| {
            let (x, y) = window(a, &f, t0, t1);
            let s = if dashed {
                Series::dashed(label, x, y)
            } else {
                Series::line(label, x, y)
            };
            s.with_color(Color::Palette(c))
        };
        let j: &Assessment = &d.judged;
        panels.push(
            Panel::new(name, Axis::time_ms(), axis)
                .with_series(s("mode A", &d.mode_a.nominal, 1, false))
                .with_series(s("mode B", &d.mode_b.nominal, 2, false))
                .with_series(s("design, 2.5 %", &j.lower, 0, true))
                .with_series(s("design, 97.5 %", &j.upper, 0, true))
                .with_series(s("design (nominal model)", &j.nominal, 0, false))
                .with_vline(RefLine::new(tc, "closing edge").with_color(Color::REFERENCE))
                .with_vline(RefLine::new(tc + t_max, "limit").with_color(Color::REFERENCE)),
        );
    }
    Ok(Figure::new(
        format!("{}: designed closing against modes A and B", op_title(d)),
        panels,
        3,
    )
    .render()?)
}

fn tradeoff_figure(ds: &[&RunDesign], target: f64) -> Result<String> {
    let mut p = Panel::new(
        "worst seating velocity over the draws against the closing-time limit",
        Axis::new("T", Unit::ms()),
        Axis::velocity(),
    );
    for (k, d) in ds.iter().enumerate() {
        let (x, y): (Vec<f64>, Vec<f64>) = d
            .tradeoff
            .iter()
            .filter_map(|(t, r)| r.map(|(v, _)| (*t, v.min(5.0))))
            .unzip();
        p = p.with_series(
            Series::line(op_title(d), x.clone(), y.clone()).with_color(Color::Palette(k)),
        );
        p = p.with_series(Series::points("", x, y).with_color(Color::Palette(k)));
    }
    p = p.with_hline(RefLine::new(target, "target").with_color(Color::REFERENCE));
    p.include_zero_y = true;
    Ok(Figure::new("Trade-off: softer seating needs more time", vec![p], 1).render()?)
}

fn results_table(designs: &[RunDesign]) -> Table {
    let mut t = Table::new(&[
        "run",
        "seating m/s [95 %]",
        "closing ms [95 %]",
        "draws meeting",
        "nominal design: seating m/s [95 %]",
        "mode A m/s, ms",
        "mode B m/s, ms",
    ])
    .with_caption("Predicted with the nominal model; bands over independent draws");
    for d in designs {
        let j = &d.judged;
        let m = |x: &Assessment| {
            format!(
                "{}, {}",
                fmt(x.seating_velocity_m_s.nominal, 1.0, 3),
                fmt(x.closing_time_s.nominal, 1e3, 2)
            )
        };
        t = t.row(vec![
            Cell::code(&d.case.id),
            Cell::text(band_text(&j.seating_velocity_m_s, 1.0, 3)).numeric(),
            Cell::text(band_text(&j.closing_time_s, 1e3, 2)).numeric(),
            Cell::text(format!(
                "{}/{} ({} on target)",
                j.draws_meeting, j.draws, j.draws_on_target
            ))
            .numeric()
            .warn(j.draws_meeting < j.draws),
            Cell::text(band_text(&d.judged_nominal.seating_velocity_m_s, 1.0, 3)).numeric(),
            Cell::text(m(&d.mode_a)).numeric(),
            Cell::text(m(&d.mode_b)).numeric(),
        ]);
    }
    t
}

fn tolerance_table(ds: &[&RunDesign]) -> Table {
    let mut t = Table::new(&[
        "operating point",
        "sd floor",
        "robust: worst m/s",
        "robust: on target",
        "nominal design: worst m/s",
        "nominal design: on target",
    ])
    .with_caption("Both designs re-judged on draws with every sd at least the floor (relative)");
    let w = |x: &Assessment| fmt(x.seating_velocity_m_s.worst, 1.0, 3);
    let on = |x: &Assessment| format!("{}/{}", x.draws_on_target, x.draws);
    for d in ds {
        for (rel, r, n) in &d.tolerance {
            t = t.row(vec![
                Cell::text(op_title(d)),
                Cell::text(format!("{:.2} %", rel * 100.0)).numeric(),
                Cell::text(w(r)).numeric(),
                Cell::text(on(r))
                    .numeric()
                    .warn(r.draws_on_target < r.draws),
                Cell::text(w(n)).numeric(),
                Cell::text(on(n))
                    .numeric()
                    .warn(n.draws_on_target < n.draws),
            ]);
        }
    }
    t
}

/// The largest sd floor at which every draw of the robust design is on target, per point.
fn tolerated(d: &RunDesign) -> Option<f64> {
    d.tolerance
        .iter()
        .filter(|(_, r, _)| r.draws_on_target == r.draws)
        .map(|(rel, _, _)| *rel)
        .fold(None, |a: Option<f64>, v| Some(a.map_or(v, |x| x.max(v))))
}

/// What one operating point's design tolerates and what it costs, in a sentence.
fn tolerance_text(d: &RunDesign, sd_scale: f64) -> String {
    let (j, jn) = (&d.judged, &d.judged_nominal);
    let tol = match (tolerated(d), d.tolerance.first()) {
        (Some(v), _) => format!("still every draw on target at a relative sd floor of {:.2} %", v * 100.0),
        (None, Some((rel, r, _))) => format!(
            "at a relative sd floor of {:.2} % on every parameter {}/{} draws on target (worst {} m/s)",
            rel * 100.0,
            r.draws_on_target,
            r.draws,
            fmt(r.seating_velocity_m_s.worst, 1.0, 3)
        ),
        (None, None) => "no wider uncertainty tried".into(),
    };
    let price = match (
        j.seating_velocity_m_s.nominal,
        jn.seating_velocity_m_s.nominal,
    ) {
        (Some(r), Some(n)) => format!("{:+.3} m/s", r - n),
        _ => "-".into(),
    };
    format!(
        "{}: {}/{} band draws on target at the fit's standard errors x {sd_scale}; {tol}. \
         Price: {price} nominal seating velocity against the design for the nominal model, \
         which meets the constraints on {}/{} of the draws.",
        op_title(d),
        j.draws_on_target,
        j.draws,
        jn.draws_meeting,
        jn.draws
    )
}

pub(super) fn page(ds: &Dataset, a: &DesignConfig, designs: &[RunDesign]) -> Result<HtmlReport> {
    let t_max = a.max_closing_time_s;
    let mut r = HtmlReport::new(format!("Soft seating by design: {}", ds.meta.name));
    r.subtitle(format!(
        "ehva design, closing time at most {:.2} ms, robust over {} draws (seed {})",
        t_max * 1e3,
        a.draws,
        a.seed
    ));
    r.section("What was designed");
    r.paragraph(
        "For every lift run the opening is kept as recorded and the closing command is \
         designed: a full-return step, a braking level and a hold level, switched on the \
         sample grid (zero-order hold). The search minimises the worst seating velocity over \
         parameter draws from the fit's uncertainty, with the closing time (closing edge to \
         first seat contact), full lift held, and no re-opening or second impact as \
         constraints. The reported values are the nominal model's; the 95 % bands come from \
         independent draws.",
    );
    r.key_values([
        (
            "effects",
            if a.effects.is_empty() {
                "none".to_string()
            } else {
                a.effects.clone()
            },
        ),
        ("closing-time limit", format!("{:.2} ms", t_max * 1e3)),
        (
            "draws (design / band)",
            format!("{} / {}", a.draws, a.band_draws),
        ),
        (
            "standard errors",
            format!("x {} , relative floor {} %", a.sd_scale, a.sd_floor * 100.0),
        ),
        ("target", format!("{} m/s", a.target_m_s)),
    ]);
    r.table(results_table(designs));
    let distinct = distinct(designs);
    r.section("Designed commands");
    r.figure("commands", "The designed closing commands from the closing edge on; the dashed line is the design for the nominal model only", commands_figure(&distinct, t_max)?)?;
    r.section("Lift, velocity and chamber pressure");
    for d in &distinct {
        r.figure(&format!("traces-{}", d.case.id), format!("{}: the robust design on the nominal model (solid) with the pointwise 95 % band over the draws (dashed), against modes A and B", op_title(d)), traces_figure(d, t_max)?)?;
    }
    r.section("Trade-off against the closing-time limit");
    r.figure(
        "tradeoff",
        format!(
            "Worst seating velocity over {} draws for each limit (a design per point)",
            a.tradeoff_draws.min(a.draws)
        ),
        tradeoff_figure(&distinct, a.target_m_s)?,
    )?;
    r.section("How much uncertainty the design tolerates, and at what price");
    let mut items = Vec::new();
    for d in &distinct {
        items.push(tolerance_text(d, a.sd_scale));
    }
    r.list(items);
    r.table(tolerance_table(&distinct));
    Ok(r)
}
