//! Exploration: hide effects in a virtual-stand dataset and diagnose it.
//! `cargo run -p ehva-diagnosis --example explore -- 3way|4way|lift SEED [sym=value ...] [effects=e1,e2] [periods=1,4] [leak=2,6]`
use ehva_data::DeviceKind;
use ehva_diagnosis::stand::*;
use ehva_diagnosis::{diagnose, DiagnoseOptions};
use ehva_estimate::rng::Rng;
use ehva_model::runmodel::{device_params, Model};
use ehva_sim::{EffectSet, Params};
use std::collections::BTreeMap;
use std::time::Instant;

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let which = args[1].as_str();
    let seed: u64 = args[2].parse().unwrap();
    let mut rng = Rng::seed(seed);
    let mut truth = match which {
        "3way" => draw_3way(&mut rng),
        "4way" => draw_4way(&mut rng),
        _ => draw_drive(&mut rng),
    };
    let mut effects = EffectSet::NONE;
    let mut fd = FlowDesign::default();
    let mut vd = ValveDesign::default();
    let mut ld = LiftDesign::default();
    let mut opts = DiagnoseOptions::default();
    let mut sensors = Sensors::default();
    for a in &args[3..] {
        let (k, v) = a.split_once('=').unwrap();
        match k {
            "effects" => effects = EffectSet::parse_list(v).unwrap(),
            "periods" => fd.periods = v.split(',').map(|x| x.parse().unwrap()).collect(),
            "leak" => {
                fd.leakage_pressures = v
                    .split(',')
                    .map(|x| x.parse::<f64>().unwrap() * 1e6)
                    .collect()
            }
            "pressures" => {
                fd.pressures = v
                    .split(',')
                    .map(|x| x.parse::<f64>().unwrap() * 1e6)
                    .collect()
            }
            "vpressures" => {
                vd.pressures = v
                    .split(',')
                    .map(|x| x.parse::<f64>().unwrap() * 1e6)
                    .collect()
            }
            "pgain" => vd.blocked_load = v == "1",
            "points" => {
                fd.points = v.parse().unwrap();
                vd.points = fd.points;
            }
            "rate" => ld.rate_hz = v.parse().unwrap(),
            "nopa" => sensors.record_pressure = false,
            "qnoise" => sensors.flow_sigma_m3s = v.parse().unwrap(),
            "dur" => ld.duration_s = v.parse().unwrap(),
            "tclose" => ld.t_close_s = v.parse().unwrap(),
            "runs" => {
                ld.runs = v
                    .split(';')
                    .map(|r| {
                        let (p, u) = r.split_once(':').unwrap();
                        (p.parse::<f64>().unwrap() * 1e6, u.parse().unwrap())
                    })
                    .collect()
            }
            "refits" => opts.max_refits = v.parse().unwrap(),
            "starts" => opts.baseline_starts = v.parse().unwrap(),
            "rtol" => opts.rtol = Some(v.parse().unwrap()),
            _ => truth.set(k, v.parse().unwrap()).unwrap(),
        }
    }
    let t = Instant::now();
    let ds = match which {
        "3way" => static_dataset(
            "stand-3way",
            DeviceKind::ServovalveThreeWay,
            &truth,
            effects,
            KNOWN_3WAY,
            &fd.runs(),
            &sensors,
            seed,
        ),
        "4way" => static_dataset(
            "stand-4way",
            DeviceKind::ServovalveFourWay,
            &truth,
            effects,
            KNOWN_4WAY,
            &vd.runs(),
            &sensors,
            seed,
        ),
        _ => lift_dataset(
            "stand-lift",
            &truth,
            effects,
            KNOWN_DRIVE,
            &ld.runs(),
            &sensors,
            seed,
        ),
    }
    .unwrap();
    eprintln!("dataset built in {:.2}s", t.elapsed().as_secs_f64());
    let model = Model::new(
        device_params(&ds, &Params::default()).unwrap(),
        EffectSet::NONE,
    );
    let t = Instant::now();
    let d = diagnose(&ds, &model, &BTreeMap::new(), &opts, &|m| {
        eprintln!("  [{:.1}s] {m}", t.elapsed().as_secs_f64())
    })
    .unwrap();
    println!("{}", d.summary());
    println!("truth: {}", effects.names());
    for s in ["C", "F_t", "k_v", "E", "V0", "x0S", "x0T", "K_QS", "K_QT"] {
        if d.baseline.parameters.contains_key(s) {
            println!("  truth {s} = {:e}", truth.get(s).unwrap());
        }
    }
    println!("elapsed {:.2}s", t.elapsed().as_secs_f64());
}
