use ehva_diagnosis::stand::*;
use ehva_diagnosis::context::Context;
use ehva_estimate::datafit::DataFitOptions;
use ehva_estimate::runmodel::{device_params, Model};
use ehva_estimate::{ParamSet, ParamSpec};
use ehva_sim::rng::Rng;
use ehva_sim::{EffectSet, Params};
fn main() {
    let args: Vec<String> = std::env::args().collect();
    let seed: u64 = args[1].parse().unwrap();
    let a: f64 = args[2].parse().unwrap();
    let mut rng = Rng::seed(seed);
    let mut truth = draw_drive(&mut rng);
    truth.a = a;
    let eff = EffectSet::parse_list("air_entrainment").unwrap();
    let mut ds = lift_dataset("x", &truth, eff, KNOWN_DRIVE, &LiftDesign::default().runs(), &Sensors::default(), seed).unwrap();
    if args.len() > 3 { for r in ds.runs.iter_mut() { let c = r.table.columns.iter_mut().find(|c| c.name == "pA_Pa").unwrap(); println!("pa0 {}", c.values[0]); c.values[0] = 0.0; } }
    let model = Model::new(device_params(&ds, &Params::default()).unwrap(), EffectSet::NONE);
    let (o, mut m) = DataFitOptions::for_dataset(&ds, &model);
    if let Ok(r) = std::env::var("RTOL") { m.sim.rtol = r.parse().unwrap(); }
    let mut ctx = Context::new(&ds, m, o.fit.lm.clone(), o.fit.clone(), 1e-4, 2500).unwrap();
    if std::env::var("PA0").is_ok() { for r in ctx.fit_runs.iter_mut() { let c = r.table.columns.iter_mut().find(|c| c.name == "pA_Pa").unwrap(); println!("fit pa0 {}", c.values[0]); c.values[0] = 0.0; } }
    let lay = ctx.layout(&[0, 1, 2]).unwrap();
    let tr = ctx.base.params.clone();
    let _ = tr;
    let mk = |c: f64, ft: f64, kv: f64, e: f64, v0: f64, a: f64| ParamSet::new(vec![
        ParamSpec::bounded("C", c, 0.0, 1000.0), ParamSpec::bounded("F_t", ft, 0.0, 300.0),
        ParamSpec::bounded("k_v", kv, 1e-16, 1e-9).log(), ParamSpec::bounded("E", e, 1e8, 3e9).log(),
        ParamSpec::bounded("V0", v0, 1e-8, 1e-4).log(), ParamSpec::bounded("a", a, 1e-4, 0.1).log()]).unwrap();
    let st = mk(truth.C, truth.F_t, truth.k_v, truth.E, truth.V0, a);
    let r = ctx.residuals(&lay, eff, &st, &st.free_values()).unwrap();
    println!("cost at truth {} (n {})", r.iter().map(|x| x*x).sum::<f64>(), r.len());
    let d = Params::default();
    for a0 in [a, 5.6e-4, 1.8e-3] {
        let s0 = mk(d.C, d.F_t, d.k_v, d.E, d.V0, a0);
        let f = ctx.local_fit(&lay, eff, &s0).unwrap();
        println!("from defaults a0={a0}: cost {} conv {} evals {} theta {:?}", f.cost, f.converged, f.evaluations, f.theta());
    }
    println!("truth {:?}", [truth.C, truth.F_t, truth.k_v, truth.E, truth.V0]);
}
