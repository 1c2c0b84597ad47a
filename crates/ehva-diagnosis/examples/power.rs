//! Power curves and false-alarm rates of `diagnose` on the virtual stand (experiments/
//! DIAGNOSIS.md, section 6.3). Release build, modest repeats (2 shared cores):
//!
//! ```sh
//! cargo run --release -p ehva-diagnosis --example power -- power 10 > power.csv
//! cargo run --release -p ehva-diagnosis --example power -- null 20 > null.csv
//! cargo run --release -p ehva-diagnosis --example power -- svg power.csv > power.svg
//! cargo run --release -p ehva-diagnosis --example power -- one 3009 1 0.9  # one 4-way AR(1) null
//! ```
//!
//! `power`: for each effect, the detectability limit `diagnose` states on a null dataset of
//! the design (seed 1000) is the unit; the effect is hidden at 0.5-4 times that distance from
//! its null in `repeats` seeded datasets (each its own valve and noise draw) and the full
//! diagnosis is run; the detection rate is the share that selects it. `null`: datasets with
//! nothing hidden, sensor noise white and with AR(1) noise (rho 0.9, twice the white sigma) on top: the share
//! selecting anything is the false-alarm rate.

use std::collections::BTreeMap;

use ehva_data::{Dataset, DeviceKind};
use ehva_diagnosis::stand::*;
use ehva_diagnosis::{diagnose, DiagnoseOptions, Diagnosis};
use ehva_estimate::rng::Rng;
use ehva_model::runmodel::{device_params, Model};
use ehva_sim::{EffectSet, Params};

/// One power experiment: an effect, its primary symbol, and the stand design that shows it.
struct Case {
    effect: &'static str,
    symbol: &'static str,
    four_way: bool,
}

const CASES: &[Case] = &[
    Case {
        effect: "hysteresis",
        symbol: "h",
        four_way: false,
    },
    Case {
        effect: "supply_line_loss",
        symbol: "R_q",
        four_way: false,
    },
    Case {
        effect: "clearance_leakage",
        symbol: "c_r",
        four_way: true,
    },
];

const FACTORS: &[f64] = &[0.5, 1.0, 2.0, 4.0];

fn dataset(seed: u64, four_way: bool, effects: &str, set: &dyn Fn(&mut Params)) -> Dataset {
    let mut rng = Rng::seed(seed);
    let (kind, mut truth, known, runs) = if four_way {
        (
            DeviceKind::ServovalveFourWay,
            draw_4way(&mut rng),
            KNOWN_4WAY,
            ValveDesign::default().runs(),
        )
    } else {
        (
            DeviceKind::ServovalveThreeWay,
            draw_3way(&mut rng),
            KNOWN_3WAY,
            FlowDesign::default().runs(),
        )
    };
    set(&mut truth);
    static_dataset(
        &format!("power-{seed}"),
        kind,
        &truth,
        EffectSet::parse_list(effects).expect("effect list"),
        known,
        &runs,
        &Sensors::default(),
        seed,
    )
    .expect("stand dataset")
}

fn run(ds: &Dataset) -> Diagnosis {
    let p = device_params(ds, &Params::default()).expect("device params");
    let model = Model::new(p, EffectSet::NONE);
    diagnose(
        ds,
        &model,
        &BTreeMap::new(),
        &DiagnoseOptions::default(),
        &|_| {},
    )
    .expect("diagnosis")
}

/// Adds AR(1) sensor noise (`e_t = rho e_{t-1} + sqrt(1 - rho^2) sigma_c w_t`) to every
/// measured channel.
fn recolour(ds: &mut Dataset, rho: f64, seed: u64) {
    let sensors = Sensors::default();
    let mut rng = Rng::seed(seed ^ 0xA11CE);
    for run in &mut ds.runs {
        for col in &mut run.table.columns {
            let sigma = match col.name.as_str() {
                "q_m3s" => sensors.flow_sigma_m3s,
                "pl_Pa" => sensors.load_pressure_sigma_pa,
                _ => continue,
            };
            // the stand's white draw stays; AR(1) noise of twice its sigma comes on top, so
            // the sensor noise is mostly coloured (lag-1 autocorrelation 0.9 x 4/5 = 0.72)
            let sc = 2.0 * sigma;
            let mut e = 0.0;
            for (k, v) in col.values.iter_mut().enumerate() {
                let w = rng.normal();
                e = if k == 0 {
                    sc * w
                } else {
                    rho * e + (1.0 - rho * rho).sqrt() * sc * w
                };
                if v.is_finite() {
                    *v += e;
                }
            }
        }
    }
}

fn power(repeats: u64) {
    println!("effect,symbol,factor,magnitude,detected,selected_other,repeats");
    for c in CASES {
        let null = run(&dataset(1000, c.four_way, "", &|_| {}));
        let Some(limit) = null
            .detectability
            .iter()
            .find(|d| d.effect == c.effect)
            .and_then(|d| d.limit)
        else {
            eprintln!("{}: no stated limit on the reference null", c.effect);
            continue;
        };
        eprintln!("{}: stated limit {} = {limit:.3e}", c.effect, c.symbol);
        for &f in FACTORS {
            let v = f * limit;
            let (mut hit, mut other) = (0, 0);
            for s in 0..repeats {
                let ds = dataset(2000 + s, c.four_way, c.effect, &|p: &mut Params| {
                    p.set(c.symbol, v).expect("symbol")
                });
                let d = run(&ds);
                if d.selected.iter().any(|x| x == c.effect) {
                    hit += 1;
                }
                if d.selected.iter().any(|x| x != c.effect) {
                    other += 1;
                }
            }
            println!(
                "{},{},{f},{v:.4e},{hit},{other},{repeats}",
                c.effect, c.symbol
            );
        }
    }
}

fn null(repeats: u64) {
    println!("noise,design,false_alarms,repeats,selected");
    for four_way in [false, true] {
        for (label, rho) in [("white", None), ("ar1_0.9", Some(0.9))] {
            let mut alarms = 0;
            let mut what = Vec::new();
            for s in 0..repeats {
                let mut ds = dataset(3000 + s, four_way, "", &|_| {});
                if let Some(r) = rho {
                    recolour(&mut ds, r, 3000 + s);
                }
                let d = run(&ds);
                if !d.selected.is_empty() {
                    alarms += 1;
                    what.push(d.selected.join("+"));
                }
            }
            println!(
                "{label},{},{alarms},{repeats},{}",
                if four_way { "4way" } else { "3way" },
                what.join(" ")
            );
        }
    }
}

/// The power curves of a `power` CSV as an SVG (detection rate against the magnitude in
/// units of the stated limit, log axis).
fn svg(path: &str) {
    let text = std::fs::read_to_string(path).expect("power csv");
    let mut curves: BTreeMap<String, Vec<(f64, f64)>> = BTreeMap::new();
    for line in text.lines().skip(1) {
        let f: Vec<&str> = line.split(',').collect();
        if f.len() < 7 {
            continue;
        }
        let (fac, hit, n): (f64, f64, f64) = (
            f[2].parse().unwrap_or(f64::NAN),
            f[4].parse().unwrap_or(f64::NAN),
            f[6].parse().unwrap_or(f64::NAN),
        );
        curves
            .entry(format!("{} ({})", f[0], f[1]))
            .or_default()
            .push((fac, hit / n));
    }
    let (w, h, l, b, t, r) = (560.0, 360.0, 60.0, 50.0, 30.0, 170.0);
    let x = |f: f64| l + (f.log2() + 1.0) / 3.0 * (w - l - r);
    let y = |p: f64| t + (1.0 - p) * (h - t - b);
    let mut s = format!(
        "<svg xmlns=\"http://www.w3.org/2000/svg\" width=\"{w}\" height=\"{h}\" font-family=\"sans-serif\" font-size=\"12\">\n<rect width=\"100%\" height=\"100%\" fill=\"white\"/>\n"
    );
    s += &format!(
        "<text x=\"{l}\" y=\"18\">Detection rate against the hidden magnitude (stated 80 % limit = 1)</text>\n"
    );
    for &f in FACTORS {
        s += &format!(
            "<line x1=\"{0}\" x2=\"{0}\" y1=\"{t}\" y2=\"{1}\" stroke=\"#ddd\"/><text x=\"{0}\" y=\"{2}\" text-anchor=\"middle\">{f}</text>\n",
            x(f),
            h - b,
            h - b + 16.0
        );
    }
    for p in [0.0, 0.2, 0.4, 0.6, 0.8, 1.0] {
        let dash = if p == 0.8 {
            " stroke-dasharray=\"4 3\""
        } else {
            ""
        };
        s += &format!(
            "<line x1=\"{l}\" x2=\"{0}\" y1=\"{1}\" y2=\"{1}\" stroke=\"#bbb\"{dash}/><text x=\"{2}\" y=\"{3}\" text-anchor=\"end\">{p:.1}</text>\n",
            w - r,
            y(p),
            l - 6.0,
            y(p) + 4.0
        );
    }
    s += &format!(
        "<text x=\"{}\" y=\"{}\" text-anchor=\"middle\">magnitude / stated limit (distance from the null)</text>\n",
        0.5 * (l + w - r),
        h - 12.0
    );
    let colours = ["#1f77b4", "#d62728", "#2ca02c", "#9467bd", "#ff7f0e"];
    for (i, (name, pts)) in curves.iter().enumerate() {
        let c = colours[i % colours.len()];
        let path: Vec<String> = pts
            .iter()
            .map(|(f, p)| format!("{:.1},{:.1}", x(*f), y(*p)))
            .collect();
        s += &format!(
            "<polyline points=\"{}\" fill=\"none\" stroke=\"{c}\" stroke-width=\"2\"/>\n",
            path.join(" ")
        );
        for (f, p) in pts {
            s += &format!(
                "<circle cx=\"{:.1}\" cy=\"{:.1}\" r=\"3\" fill=\"{c}\"/>\n",
                x(*f),
                y(*p)
            );
        }
        s += &format!(
            "<text x=\"{}\" y=\"{}\" fill=\"{c}\">{name}</text>\n",
            w - r + 8.0,
            t + 16.0 * (i as f64 + 1.0)
        );
    }
    s += "</svg>\n";
    print!("{s}");
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let n = |i: usize, d: u64| args.get(i).and_then(|s| s.parse().ok()).unwrap_or(d);
    match args.get(1).map(String::as_str) {
        Some("power") => power(n(2, 10)),
        Some("null") => null(n(2, 20)),
        Some("one") => {
            // one null dataset in full: `one <seed> <4way: 0|1> <rho or 0 for white>`
            let four_way = n(3, 1) == 1;
            let mut ds = dataset(n(2, 3000), four_way, "", &|_| {});
            let rho: f64 = args.get(4).and_then(|s| s.parse().ok()).unwrap_or(0.0);
            if rho > 0.0 {
                recolour(&mut ds, rho, n(2, 3000));
            }
            print!("{}", run(&ds).summary());
        }
        Some("svg") => svg(args.get(2).map(String::as_str).unwrap_or("power.csv")),
        _ => eprintln!(
            "usage: power (power|null) [repeats] | one seed 4way(0|1) rho | svg power.csv"
        ),
    }
}
