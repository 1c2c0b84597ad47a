//! `ehva design`: parses the options (or names the design study file) and prints; the
//! design itself is `ehva_study::design`.

use std::path::{Path, PathBuf};

use anyhow::Result;
use clap::Args;

use ehva_study::design::{self, DesignConfig};

use crate::progress::Reporter;

#[derive(Args, Debug, Clone)]
pub struct DesignArgs {
    /// Lift dataset: its runs give the operating points and the recorded openings.
    #[arg(required_unless_present = "study")]
    pub dir: Option<PathBuf>,
    /// Fitted model (flat TOML, e.g. the --out of a fit or diagnosis); its [stderr] and [ci95]
    /// tables give the parameter uncertainty.
    #[arg(long, value_name = "P.toml", required_unless_present = "study")]
    pub fix: Option<PathBuf>,
    /// Comma-separated effects to switch on (the fitted model's; see `ehva effects`).
    #[arg(long, value_name = "e1,e2", default_value = "")]
    pub effects: String,
    /// Closing edge to first seat contact, at most [s].
    #[arg(long, value_name = "T", default_value_t = 8e-3)]
    pub max_closing_time_s: f64,
    /// The search holds every draw this much inside the limit [s] (a guard for what the
    /// draws do not cover).
    #[arg(long, value_name = "S", default_value_t = 1e-4)]
    pub closing_margin_s: f64,
    /// Output folder: an inputs-only dataset of the designed commands plus design.json.
    #[arg(long, value_name = "OUT", required_unless_present = "study")]
    pub out: Option<PathBuf>,
    /// Further parameter files whose [stderr]/[ci95] tables add uncertainty (e.g. the fit
    /// the fixed servovalve came from); the --fix file comes first.
    #[arg(long, value_name = "F.toml")]
    pub uncertainty: Vec<PathBuf>,
    /// Factor on the standard errors of the draws (the fit's statistics know nothing of
    /// model error).
    #[arg(long, default_value_t = 3.0)]
    pub sd_scale: f64,
    /// Relative floor of every drawn standard deviation (0.01 = 1 % of the value).
    #[arg(long, default_value_t = 0.0)]
    pub sd_floor: f64,
    /// Parameter draws the design is made robust over (the nominal model is the first).
    #[arg(long, default_value_t = 16)]
    pub draws: usize,
    /// Independent draws for the reported 95 % bands.
    #[arg(long, default_value_t = 64)]
    pub band_draws: usize,
    /// Seed of the draws and the search.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Closing-time limits of the trade-off curve [s] (default 0.8, 0.9, 1.25, 1.5 T; the
    /// design's own T is always on it); `none` for no curve.
    #[arg(long, value_name = "T1,T2", default_value = "")]
    pub tradeoff_s: String,
    /// Draws per trade-off design.
    #[arg(long, default_value_t = 8)]
    pub tradeoff_draws: usize,
    /// Relative sd floors at which the designs are re-judged (tolerated uncertainty).
    #[arg(
        long,
        value_name = "R1,R2",
        value_delimiter = ',',
        default_value = "0.0025,0.005,0.01,0.02"
    )]
    pub tolerance: Vec<f64>,
    /// Draws per tolerance level.
    #[arg(long, default_value_t = 32)]
    pub tolerance_draws: usize,
    /// Seating velocity the report counts a draw as on target at [m/s].
    #[arg(long, default_value_t = 0.1)]
    pub target_m_s: f64,
    /// Random commands screened before the Nelder-Mead searches.
    #[arg(long, default_value_t = 96)]
    pub screen: usize,
    /// Nelder-Mead searches.
    #[arg(long, default_value_t = 4)]
    pub starts: usize,
    /// Iterations per Nelder-Mead search.
    #[arg(long, default_value_t = 120)]
    pub iters: u64,
    /// Rounds of the polish on the sample grid after the Nelder-Mead searches.
    #[arg(long, default_value_t = 30)]
    pub polish: usize,
    /// Write an HTML report folder (index.html, summary.md, figures).
    #[arg(long, value_name = "DIR")]
    pub report: Option<PathBuf>,
    /// A design study file (format `ehva-design/1`, see docs/DESIGN.md): the keys above,
    /// paths relative to the file.
    #[arg(long, value_name = "STUDY.toml", conflicts_with_all = ["dir", "fix", "out"])]
    pub study: Option<PathBuf>,
    /// Servovalve model: `reduced` (MODEL.md 1.2) or `two-stage` (1.3).
    #[arg(long, default_value = "reduced", value_parser = ["reduced", "two-stage"])]
    pub servovalve: String,
    /// Relative tolerance of the lift-trace integrator.
    #[arg(long, default_value_t = ehva_sim::drive::SimOptions::default().rtol)]
    pub rtol: f64,
}

impl DesignArgs {
    /// The design settings of the options.
    fn config(&self) -> DesignConfig {
        DesignConfig {
            dir: self.dir.clone(),
            fix: self.fix.clone(),
            effects: self.effects.clone(),
            max_closing_time_s: self.max_closing_time_s,
            closing_margin_s: self.closing_margin_s,
            out: self.out.clone(),
            uncertainty: self.uncertainty.clone(),
            sd_scale: self.sd_scale,
            sd_floor: self.sd_floor,
            draws: self.draws,
            band_draws: self.band_draws,
            seed: self.seed,
            tradeoff_s: self.tradeoff_s.clone(),
            tradeoff_draws: self.tradeoff_draws,
            tolerance: self.tolerance.clone(),
            tolerance_draws: self.tolerance_draws,
            target_m_s: self.target_m_s,
            screen: self.screen,
            starts: self.starts,
            iters: self.iters,
            polish: self.polish,
            report: self.report.clone(),
            servovalve: self.servovalve.clone(),
            rtol: self.rtol,
        }
    }
}

/// `ehva design`.
pub fn run(a: &DesignArgs) -> Result<i32> {
    let config = match &a.study {
        Some(p) => design::config_from_study(p, &a.config())?,
        None => a.config(),
    };
    print!("{}", design::run(&config, &Reporter::new(false))?);
    Ok(0)
}

/// `ehva run` on a design study file: the same as `ehva design --study FILE`.
pub fn run_study(path: &Path) -> Result<i32> {
    let config = design::config_from_study(path, &DesignConfig::default())?;
    print!("{}", design::run(&config, &Reporter::new(false))?);
    Ok(0)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn option_defaults_are_the_design_defaults() {
        #[derive(clap::Parser)]
        struct One {
            #[command(flatten)]
            a: DesignArgs,
        }
        let one = <One as clap::Parser>::try_parse_from(["design", "--study", "s.toml"]).unwrap();
        let c = one.a.config();
        assert_eq!(c, DesignConfig::default());
        assert_eq!(one.a.study.as_deref(), Some(Path::new("s.toml")));
    }
}
