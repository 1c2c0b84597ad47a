//! The parameter set of MODEL.md section 5, by symbol, SI units.
//!
//! One flat struct holds every symbol so that the right-hand sides read fields directly (no map
//! lookups in the hot loop), while fitting, parameter files and reports address the same fields
//! by their stable symbol through [`Params::get`] / [`Params::set`].
//!
//! Defaults are the workbench's nominal drive: the values the seeds and bench datasheets give,
//! and, for what they do not give, values chosen by fitting the figures of MODEL.md 3.3
//! (see `docs/NOMINAL.md` and `experiments/nominal/`).

use crate::SimError;

macro_rules! params {
    ($( $(#[$doc:meta])* $field:ident : $unit:literal = $default:expr ; )*) => {
        /// Every model parameter, by its MODEL.md section 5 symbol (field name = symbol).
        #[derive(Debug, Clone, PartialEq)]
        #[allow(non_snake_case)]
        pub struct Params {
            $( $(#[$doc])* pub $field: f64, )*
        }

        impl Default for Params {
            fn default() -> Self {
                Params { $( $field: $default, )* }
            }
        }

        /// Symbol, unit and one-line meaning of every parameter, in declaration order.
        pub const SYMBOLS: &[ParamInfo] = &[
            $( ParamInfo { symbol: stringify!($field), unit: $unit, doc: concat!($(stringify!($doc)),*) }, )*
        ];

        impl Params {
            /// The value of `symbol`, or `None` when no such parameter exists.
            pub fn get(&self, symbol: &str) -> Option<f64> {
                match symbol {
                    $( stringify!($field) => Some(self.$field), )*
                    _ => None,
                }
            }

            /// Sets `symbol` to `value`. Unknown symbols and non-finite values (other than
            /// `k_st = inf`, the rigid seat) are refused.
            pub fn set(&mut self, symbol: &str, value: f64) -> Result<(), SimError> {
                if value.is_nan() || (value.is_infinite() && symbol != "k_st") {
                    return Err(SimError::BadParameter { symbol: symbol.to_string(), value });
                }
                match symbol {
                    $( stringify!($field) => { self.$field = value; Ok(()) } )*
                    _ => Err(SimError::UnknownParameter(symbol.to_string())),
                }
            }
        }
    };
}

/// Description of one parameter symbol.
#[derive(Debug, Clone, Copy)]
pub struct ParamInfo {
    pub symbol: &'static str,
    pub unit: &'static str,
    /// The doc comment of the field (raw, as `doc = "..."`); use [`ParamInfo::meaning`].
    pub doc: &'static str,
}

impl ParamInfo {
    /// The one-line meaning, stripped of the doc attribute syntax.
    pub fn meaning(&self) -> String {
        self.doc
            .split("doc =")
            .filter_map(|s| {
                let s = s.trim().trim_matches('"').trim();
                (!s.is_empty()).then(|| s.replace("\\\"", "\""))
            })
            .collect::<Vec<_>>()
            .join(" ")
    }
}

params! {
    // --- 1.1 coil
    /// coil resistance
    R: "Ohm" = 100.0;
    /// coil inductance
    L: "H" = 0.16011000475379825;
    // --- 1.2 reduced servovalve
    /// spool gain
    k_x: "m/A" = 0.0025;
    /// null bias current
    i_0: "A" = 0.0;
    /// spool travel limit
    x_max: "m" = 2.5e-4;
    /// reduced servovalve natural frequency
    w_v: "rad/s" = 753.982_236_861_550_3;
    /// reduced servovalve damping ratio
    z_v: "-" = 0.7;
    // --- 2 metering edges, 3-way
    /// flow coefficient of the 3-way inlet edge PA
    K_QS: "m^2/(s Pa^0.5)" = 6.0e-4;
    /// flow coefficient of the 3-way return edge AT
    K_QT: "m^2/(s Pa^0.5)" = 0.0007039358477464641;
    /// lap of the 3-way inlet edge (positive = overlap)
    x0S: "m" = 3.0e-5;
    /// lap of the 3-way return edge (positive = overlap)
    x0T: "m" = 1.5e-5;
    // --- 2 metering edges, 4-way
    /// flow coefficient of edge PA (4-way)
    K_PA: "m^2/(s Pa^0.5)" = 6.0e-4;
    /// flow coefficient of edge AT (4-way)
    K_AT: "m^2/(s Pa^0.5)" = 6.0e-4;
    /// flow coefficient of edge PB (4-way)
    K_PB: "m^2/(s Pa^0.5)" = 6.0e-4;
    /// flow coefficient of edge BT (4-way)
    K_BT: "m^2/(s Pa^0.5)" = 6.0e-4;
    /// lap of edge PA (4-way, positive = overlap)
    x_PA: "m" = 0.0;
    /// lap of edge AT (4-way, positive = overlap)
    x_AT: "m" = 0.0;
    /// lap of edge PB (4-way, positive = overlap)
    x_PB: "m" = 0.0;
    /// lap of edge BT (4-way, positive = overlap)
    x_BT: "m" = 0.0;
    /// spool diameter
    d_s: "m" = 0.0068;
    /// dynamic viscosity of the oil
    mu: "Pa s" = 0.03;
    /// oil density
    rho: "kg/m^3" = 870.0;
    /// smoothing pressure of the signed square root (numerics only, MODEL.md 2)
    p_num: "Pa" = 1.0e3;
    // --- 3.1 chamber
    /// dead volume of the actuator chamber
    V0: "m^3" = 9.999978585082317e-6;
    /// oil bulk modulus
    E: "Pa" = 1.4e9;
    /// chamber leakage coefficient
    k_v: "m^3/(s Pa)" = 1.8910064508240246e-12;
    /// vapour floor of the chamber pressure
    p_min: "Pa" = -0.09e6;
    // --- 3.2 valve and piston
    /// piston area
    A: "m^2" = 7.854e-5;
    /// piston stroke to its stop
    y_pmax: "m" = 0.008;
    // --- 3.4 double-acting drive (defaults: docs/READINGS.md, "drive/double")
    /// annulus area of chamber B below the piston (double-acting drive; default 0.6 A)
    A_B: "m^2" = 4.7124e-5;
    /// dead volume of chamber B (double-acting drive; default = V0)
    V0B: "m^3" = 9.999978585082317e-6;
    /// piston with rod
    m_p: "kg" = 0.03;
    /// valve assembly (valve + cap + locks + spring/3)
    m_v: "kg" = 0.055_333_333_333_333_33;
    /// spring rate
    k: "N/m" = 20_000.0;
    /// spring force at the closed position
    F_0: "N" = 210.0;
    /// viscous friction, piston and valve together
    C: "N s/m" = 20.0;
    /// Coulomb friction, piston and valve together
    F_t: "N" = 5.0;
    /// viscous friction, valve alone
    C_v: "N s/m" = 5.0;
    /// Coulomb friction, valve alone
    F_tv: "N" = 1.0;
    /// valve seat diameter
    D_vs: "m" = 0.0277;
    /// gravitational acceleration (opening direction is downward, +y)
    g: "m/s^2" = 9.806_65;
    /// regularisation speed of the Coulomb sign
    v_e: "m/s" = 1.0e-3;
    /// speed below which the valve stays with the piston at the stop
    v_rest: "m/s" = 1.0e-3;
    // --- 1.3 two-stage servovalve (defaults mapped from seed 003 Table 1, see servovalve.rs)
    /// armature moment of inertia
    J: "kg m^2" = 5.0e-6;
    /// armature viscous damping
    c_phi: "N m s/rad" = 1.0e-2;
    /// feedback spring stiffness
    k_s: "N/m" = 1.24e4;
    /// feedback spring length (lever)
    l_s: "m" = 0.0127;
    /// nozzle flow/pressure feedback factor of the armature
    chi: "-" = 8.75;
    /// nozzle diameter
    d_d: "m" = 2.5e-3;
    /// flapper length (nozzle lever)
    l_h: "m" = 0.019;
    /// nozzle pressure gain per armature angle
    k_phi: "Pa/rad" = 1.0e8;
    /// torque motor constant
    k_i: "N m/A" = 1.14;
    /// spool mass
    m_s: "kg" = 0.0252;
    /// spool viscous friction
    c_s: "N s/m" = 3.32;
    /// spool Coulomb friction
    F_ts: "N" = 0.0;
    /// flow-force angle factor (k_ff = 0.72/sqrt(xi) pi d_s)
    xi: "-" = 1000.0;
    // --- 4 effect catalogue
    /// supply line resistance (supply_dynamics)
    R_s: "Pa s/m^3" = 0.0;
    /// supply capacitance at the valve (supply_dynamics)
    C_s: "m^3/Pa" = 1.0e-12;
    /// air fraction at atmospheric pressure (air_entrainment)
    a: "-" = 0.0;
    /// laminar transition pressure at 10 um opening (laminar_transition)
    p_c0: "Pa" = 0.0;
    /// radial clearance (clearance_leakage)
    c_r: "m" = 0.0;
    /// seat contact stiffness (seat_compliance; inf = rigid)
    k_st: "N/m" = f64::INFINITY;
    /// seat contact damping (seat_compliance)
    c_st: "N s/m" = 0.0;
    /// static (breakaway) friction (stribeck_friction; = F_t at null)
    F_s: "N" = 5.0;
    /// Stribeck velocity (stribeck_friction)
    v_s: "m/s" = 0.01;
    /// sensor time constant (sensor_lag)
    tau_m: "s" = 0.0;
    /// line volume (line_dynamics)
    V_l: "m^3" = 1.0e-6;
    /// line resistance (line_dynamics)
    R_l: "Pa s/m^3" = 0.0;
    /// flow-force stiffening per pascal (spool_flow_force, flow_force)
    kappa: "1/Pa" = 0.0;
    /// spring surge node mass (spring_surge; 0 = off)
    m_sp: "kg" = 0.0;
    /// spring surge node damping (spring_surge)
    c_sp: "N s/m" = 0.0;
    /// supply line quadratic loss (supply_line_loss)
    R_q: "Pa s^2/m^6" = 0.0;
    /// hysteresis play half-width (hysteresis)
    h: "A" = 0.0;
    /// pilot-stage leakage conductance (pilot_flow)
    G_p: "m^3/(s Pa^0.5)" = 0.0;
    // --- 6 ER pilot-stage servovalve (seed 002 Appendix 1; readings in docs/READINGS.md, "er").
    // The main stage reuses `d_s`, `m_s`, `c_s`, `rho` (MODEL.md 6.3 names them so); an ER
    // dataset's [device] table sets them (8 mm, 10.86 g, HLP 46 880 kg/m^3).
    /// ER fluid viscosity at zero field (Carreau-Yasuda eta_0, MODEL.md 6.1)
    eta_0: "Pa s" = 0.026;
    /// ER field viscosity coefficient k_eta (eta rises as k_eta e^m_eta, e in kV/mm)
    k_eta: "Pa s (kV/mm)^-m_eta" = 30.25;
    /// ER field viscosity exponent m_eta
    m_eta: "-" = 1.431;
    /// ER Carreau time constant coefficient k_lam (lam = k_lam e^m_lam, e in kV/mm)
    k_lam: "s (kV/mm)^-m_lam" = 0.034;
    /// ER Carreau time constant field exponent m_lam
    m_lam: "-" = 0.39;
    /// ER Carreau-Yasuda power-law index n (n - 1 = -0.77)
    n_cy: "-" = 0.23;
    /// ER Carreau-Yasuda transition exponent a
    a_cy: "-" = 0.45;
    /// ER valve gap mean diameter (inner electrode 15.9 mm + gap height)
    D_er: "m" = 0.0169;
    /// ER valve gap height
    h_er: "m" = 1.0e-3;
    /// ER valve gap length
    l_er: "m" = 0.082;
    /// ER half-bridge hydraulic resistance (one gap at zero field)
    R_h: "Pa s/m^3" = 0.475e9;
    /// ER half-bridge hydraulic capacity
    C_h: "m^3/Pa" = 8.37e-14;
    /// ER half-bridge hydraulic inertance
    L_h: "Pa s^2/m^3" = 45.3e4;
    /// ER fluid bulk modulus (reference; C_h is the model input)
    E_er: "Pa" = 0.3e9;
    /// ER fluid density (reference; L_h is the model input)
    rho_er: "kg/m^3" = 1030.0;
    /// ER fluid impedance numerator time constant T_1 (G_C denominator)
    T_1: "s" = 0.399e-3;
    /// ER fluid impedance denominator time constant T_2
    T_2: "s" = 0.179e-3;
    /// ER fluid impedance denominator time constant T_3
    T_3: "s" = 0.777e-3;
    /// ER main stage: rate of one of the two centring springs
    k_sp: "N/m" = 62.5e3;
    /// ER main stage: flow-force stiffness per pascal of supply (159 N/(m bar))
    k_ff_er: "N/(m Pa)" = 1.59e-3;
    /// ER main stage: orifice discharge coefficient
    c_q_er: "-" = 0.66;
    /// ER main stage: ported width of one metering edge (free; fitted to 18 L/min at 180 bar)
    w_er: "m" = 3.4e-3;
    /// ER main stage: lap of every metering edge (positive = overlap; free)
    x_lap: "m" = 0.0;
    /// ER main stage: effective diaphragm area the control pressures act on (reading: A_s)
    A_d: "m^2" = 5.026_548_245_743_669e-5;
    /// ER yield stress per (kV/mm)^2 (er_yield_stress; 0 = the Carreau law alone)
    k_ty: "Pa/(kV/mm)^2" = 0.0;
    // --- 1.4 flapper-nozzle servovalve (seed 003 Table 1; J, c_phi, k_i, k_s, m_s, c_s, F_ts,
    // d_s, E, rho are shared with 1.3 and keep their defaults: a dataset's [device] sets them)
    /// flexure-tube stiffness minus magnetic stiffness of the torque motor (flapper, 1.4)
    k_a: "N m/rad" = 0.0;
    /// flapper length, pivot to nozzle axis (flapper, 1.4)
    r_f: "m" = 0.019;
    /// feedback-spring length below the nozzle axis (flapper, 1.4)
    b_f: "m" = 0.0127;
    /// nozzle diameter (flapper, 1.4)
    d_n: "m" = 2.5e-3;
    /// fixed inlet orifice diameter (flapper, 1.4)
    d_o: "m" = 0.71e-3;
    /// null flapper-nozzle gap (flapper, 1.4)
    x_f0: "m" = 76.2e-6;
    /// pilot discharge coefficient, orifice and nozzle (flapper, 1.4)
    c_dn: "-" = 0.6;
    /// both spool end chambers with channels (flapper, 1.4)
    V_c: "m^3" = 6.44e-6;
    /// end-to-end spool leakage coefficient (flapper, 1.4)
    k_lp: "m^3/(s Pa)" = 6.56e-12;
    /// main-stage discharge coefficient (flapper, 1.4)
    c_dm: "-" = 0.67;
    /// main-stage port width (flapper, 1.4)
    w: "m" = 0.0406;
    /// main-stage jet angle (flapper, 1.4; 69 deg)
    alpha_j: "rad" = 1.2043;
    /// damping length P-A (flapper, 1.4)
    l_d1: "m" = 0.05;
    /// damping length B-T (flapper, 1.4)
    l_d2: "m" = 0.05;
    /// metering orifices counted in the steady flow force (flapper, 1.4)
    n_ff: "-" = 1.0;
    /// flapper rest offset toward the left nozzle (flapper_null_bias)
    x_fb: "m" = 0.0;
    /// supply pressure of a dynamic servovalve run that takes it from the parameters (run key
    /// `supply_pressure_from = "p_S"`: conditions read off a figure and fitted, seed 003)
    p_S: "Pa" = 2.0e6;
    /// step current of a dynamic servovalve run whose `i_A` column is the step's shape
    /// (run key `input_scale_from = "i_step"`: i = i_step i_A)
    i_step: "A" = 0.01;
}

impl Params {
    /// Applies `symbol = value` pairs in order; stops at the first refused pair.
    pub fn with<'a, I>(mut self, pairs: I) -> Result<Self, SimError>
    where
        I: IntoIterator<Item = (&'a str, f64)>,
    {
        for (s, v) in pairs {
            self.set(s, v)?;
        }
        Ok(self)
    }

    /// Whether `symbol` names a parameter.
    pub fn is_symbol(symbol: &str) -> bool {
        SYMBOLS.iter().any(|p| p.symbol == symbol)
    }

    /// Unit of `symbol`, if it exists.
    pub fn unit(symbol: &str) -> Option<&'static str> {
        SYMBOLS.iter().find(|p| p.symbol == symbol).map(|p| p.unit)
    }

    /// Total moving mass together, `m = m_p + m_v` (MODEL.md 3.2).
    pub fn m_total(&self) -> f64 {
        self.m_p + self.m_v
    }

    /// Seat area `A_z = pi D_vs^2 / 4` (MODEL.md 3.2).
    pub fn seat_area(&self) -> f64 {
        std::f64::consts::PI * self.D_vs * self.D_vs / 4.0
    }
}

// Parameter checks shared by every device (a value the physics cannot use names its symbol).

pub(crate) fn need(symbol: &str, value: f64, ok: bool, what: &str) -> Result<(), SimError> {
    if !value.is_finite() {
        return Err(SimError::BadParameter {
            symbol: symbol.to_string(),
            value,
        });
    }
    if !ok {
        return Err(SimError::InvalidInput(format!(
            "parameter `{symbol}` = {value} must be {what}"
        )));
    }
    Ok(())
}

pub(crate) fn positive(symbol: &str, value: f64) -> Result<f64, SimError> {
    need(symbol, value, value > 0.0, "> 0")?;
    Ok(value)
}

pub(crate) fn non_negative(symbol: &str, value: f64) -> Result<f64, SimError> {
    need(symbol, value, value >= 0.0, ">= 0")?;
    Ok(value)
}

pub(crate) fn finite(symbol: &str, value: f64) -> Result<f64, SimError> {
    need(symbol, value, true, "finite")?;
    Ok(value)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn get_set_round_trip_every_symbol() {
        let mut p = Params::default();
        for (n, info) in SYMBOLS.iter().enumerate() {
            let v = 1.0 + n as f64;
            p.set(info.symbol, v).unwrap();
            assert_eq!(p.get(info.symbol), Some(v), "{}", info.symbol);
        }
    }

    #[test]
    fn unknown_and_nan_refused() {
        let mut p = Params::default();
        assert!(matches!(
            p.set("nope", 1.0),
            Err(SimError::UnknownParameter(_))
        ));
        assert!(matches!(
            p.set("k", f64::NAN),
            Err(SimError::BadParameter { .. })
        ));
        assert!(p.set("k_st", f64::INFINITY).is_ok());
        assert!(p.set("k", f64::INFINITY).is_err());
    }

    #[test]
    fn symbols_are_unique_and_documented() {
        let mut names: Vec<_> = SYMBOLS.iter().map(|p| p.symbol).collect();
        names.sort();
        names.dedup();
        assert_eq!(names.len(), SYMBOLS.len());
        for p in SYMBOLS {
            assert!(!p.meaning().is_empty(), "{} undocumented", p.symbol);
        }
    }
}
