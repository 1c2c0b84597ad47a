//! The in-memory dataset: what `dataset.toml` and the run CSVs say, in SI units.

use std::collections::BTreeMap;
use std::fmt;
use std::str::FromStr;

use serde::Serialize;

use crate::units::Conversion;

/// The only format this crate reads and writes.
pub const FORMAT: &str = "ehva-dataset/1";

/// Equality used throughout the crate: bitwise, except that every NaN (a missing value) equals
/// every other NaN.
pub fn same_value(a: f64, b: f64) -> bool {
    (a.is_nan() && b.is_nan()) || a.to_bits() == b.to_bits()
}

fn same_values(a: &[f64], b: &[f64]) -> bool {
    a.len() == b.len() && a.iter().zip(b).all(|(x, y)| same_value(*x, *y))
}

fn same_maps(a: &BTreeMap<String, f64>, b: &BTreeMap<String, f64>) -> bool {
    a.len() == b.len()
        && a.iter()
            .zip(b)
            .all(|((ka, va), (kb, vb))| ka == kb && same_value(*va, *vb))
}

/// A whole dataset folder.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Dataset {
    pub meta: Meta,
    pub device: Device,
    pub runs: Vec<Run>,
}

impl Dataset {
    /// The run with this id.
    pub fn run(&self, id: &str) -> Option<&Run> {
        self.runs.iter().find(|r| r.id == id)
    }

    /// The run ids, comma-separated (for messages naming the runs there are).
    pub fn run_ids(&self) -> String {
        self.runs
            .iter()
            .map(|r| r.id.as_str())
            .collect::<Vec<_>>()
            .join(", ")
    }

    /// The distinct tests of the runs, in [`TestKind::ALL`] order.
    pub fn tests(&self) -> Vec<TestKind> {
        TestKind::ALL
            .into_iter()
            .filter(|t| self.runs.iter().any(|r| r.test == *t))
            .collect()
    }
}

/// The top-level keys of `dataset.toml`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Meta {
    /// Always [`FORMAT`] for a dataset this crate loaded.
    pub format: String,
    /// Folder-safe identifier (`[A-Za-z0-9._-]`, not starting with a dot).
    pub name: String,
    /// Optional one-line description.
    pub title: Option<String>,
    /// Optional free text: rig, paper, repository and commit.
    pub source: Option<String>,
    /// True when generated; `false` when the key is absent.
    pub synthetic: bool,
    /// Any other top-level key, kept as written.
    pub extra: BTreeMap<String, toml::Value>,
}

impl Meta {
    /// Whether the dataset declares itself an input set (top-level `inputs_only = true`):
    /// measured columns are then optional (DATA.md extension; see the crate docs).
    pub fn inputs_only(&self) -> bool {
        matches!(
            self.extra.get("inputs_only"),
            Some(toml::Value::Boolean(true))
        )
    }

    /// Metadata with the current format and nothing else.
    pub fn new(name: impl Into<String>) -> Self {
        Meta {
            format: FORMAT.to_string(),
            name: name.into(),
            title: None,
            source: None,
            synthetic: false,
            extra: BTreeMap::new(),
        }
    }
}

/// The unit under test (`[device]`).
#[derive(Debug, Clone, Serialize)]
pub struct Device {
    pub kind: DeviceKind,
    /// Every numeric `[device]` key other than `kind`: MODEL.md section 5 symbols, SI, known.
    pub params: BTreeMap<String, f64>,
    /// `[device.notes]`: free text per symbol.
    pub notes: BTreeMap<String, String>,
    /// `[device] pilot_model`: the servovalve model by name (MODEL.md 1.4:
    /// `"flapper_nozzle_seed003"`); `None` = the workbench's default for the kind.
    pub pilot_model: Option<String>,
}

impl Device {
    pub fn new(kind: DeviceKind) -> Self {
        Device {
            kind,
            params: BTreeMap::new(),
            notes: BTreeMap::new(),
            pilot_model: None,
        }
    }
}

impl PartialEq for Device {
    fn eq(&self, o: &Self) -> bool {
        self.kind == o.kind
            && same_maps(&self.params, &o.params)
            && self.notes == o.notes
            && self.pilot_model == o.pilot_model
    }
}

macro_rules! named_enum {
    ($(#[$m:meta])* $name:ident, $what:literal { $($(#[$vm:meta])* $var:ident => $s:literal),+ $(,)? }) => {
        $(#[$m])*
        #[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize)]
        pub enum $name {
            $($(#[$vm])* #[serde(rename = $s)] $var),+
        }

        impl $name {
            /// Every variant, in declaration order.
            pub const ALL: [$name; [$($s),+].len()] = [$($name::$var),+];

            /// The name used in `dataset.toml`.
            pub fn as_str(self) -> &'static str {
                match self {
                    $($name::$var => $s),+
                }
            }

            /// The accepted names, comma separated, for messages.
            pub fn names() -> String {
                [$($s),+].join(", ")
            }
        }

        impl fmt::Display for $name {
            fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
                f.write_str(self.as_str())
            }
        }

        impl FromStr for $name {
            type Err = String;
            fn from_str(s: &str) -> Result<Self, String> {
                match s {
                    $($s => Ok($name::$var),)+
                    _ => Err(format!("unknown {} {:?} (known: {})", $what, s, Self::names())),
                }
            }
        }
    };
}

named_enum!(
    /// `[device] kind`.
    DeviceKind, "device kind" {
        ServovalveThreeWay => "servovalve_3way",
        ServovalveFourWay => "servovalve_4way",
        ValveDrive => "valve_drive",
        /// Double-acting drive (MODEL.md 3.4): chamber A opens, chamber B closes.
        ValveDriveDouble => "valve_drive_double",
        /// ER pilot-stage servovalve (MODEL.md 6, seed 002).
        ServovalveEr => "servovalve_er",
    }
);

named_enum!(
    /// `[[run]] test` (DATA.md "Run tests and their columns").
    TestKind, "test" {
        NoLoadFlow => "no_load_flow",
        BlockedLoadPressure => "blocked_load_pressure",
        InternalLeakage => "internal_leakage",
        PressureFlow => "pressure_flow",
        LiftTrace => "lift_trace",
        /// Dynamic servovalve test (DATA.md, ISO 10770-1): a current step at no load.
        StepResponse => "step_response",
        /// Dynamic servovalve test (DATA.md): amplitude and phase per frequency.
        FrequencyResponse => "frequency_response",
        /// ER valve static law (MODEL.md 6.1, seed 002 Fig. 6): drop against flow and field.
        ErPressureDrop => "er_pressure_drop",
        /// ER servovalve output flow against the control pressure difference (seed 002 Fig. 15).
        FlowVsControlPressure => "flow_vs_control_pressure",
        /// ER servovalve output flow against the field amplitude (seed 002 Fig. 16).
        FlowVsField => "flow_vs_field",
    }
);

named_enum!(
    /// The tested edge of a 3-way no-load-flow run (`edge = "PA"` or `"AT"`).
    Edge3, "edge" {
        /// Supply to port A.
        PA => "PA",
        /// Port A to tank.
        AT => "AT",
    }
);

impl DeviceKind {
    /// Whether a unit of this kind can be put through `test`.
    pub fn supports(self, test: TestKind) -> bool {
        use TestKind::*;
        match self {
            DeviceKind::ServovalveThreeWay => {
                matches!(test, NoLoadFlow | InternalLeakage | PressureFlow)
            }
            DeviceKind::ServovalveFourWay => {
                matches!(
                    test,
                    NoLoadFlow
                        | BlockedLoadPressure
                        | InternalLeakage
                        | PressureFlow
                        | StepResponse
                        | FrequencyResponse
                )
            }
            DeviceKind::ValveDrive | DeviceKind::ValveDriveDouble => test == LiftTrace,
            DeviceKind::ServovalveEr => matches!(
                test,
                FrequencyResponse | ErPressureDrop | FlowVsControlPressure | FlowVsField
            ),
        }
    }

    /// The tests this kind supports, comma separated.
    pub fn supported_tests(self) -> String {
        TestKind::ALL
            .into_iter()
            .filter(|t| self.supports(*t))
            .map(TestKind::as_str)
            .collect::<Vec<_>>()
            .join(", ")
    }
}

impl TestKind {
    /// Required columns other than the input, canonical names (DATA.md table).
    pub fn required_columns(self) -> &'static [&'static str] {
        match self {
            TestKind::NoLoadFlow | TestKind::InternalLeakage => &["q_m3s"],
            TestKind::BlockedLoadPressure => &["pl_Pa"],
            TestKind::PressureFlow => &["dp_Pa", "q_m3s"],
            TestKind::LiftTrace => &["t_s", "y_m"],
            TestKind::StepResponse => &["t_s", "q_m3s"],
            TestKind::FrequencyResponse => &["f_Hz", "amplitude_dB", "phase_deg"],
            TestKind::ErPressureDrop => &["q_m3s", "e_kVmm", "dp_Pa"],
            TestKind::FlowVsControlPressure => &["pd_Pa", "q_m3s"],
            TestKind::FlowVsField => &["e_kVmm", "q_m3s"],
        }
    }

    /// The measured channels among [`TestKind::required_columns`]: what a fit compares. A dataset
    /// that declares `inputs_only = true` (input sets for `ehva simulate`) may leave them out.
    pub fn measured_columns(self) -> &'static [&'static str] {
        match self {
            TestKind::NoLoadFlow | TestKind::InternalLeakage | TestKind::PressureFlow => &["q_m3s"],
            TestKind::BlockedLoadPressure => &["pl_Pa"],
            TestKind::LiftTrace => &["y_m"],
            TestKind::StepResponse => &["q_m3s"],
            TestKind::FrequencyResponse => &["amplitude_dB", "phase_deg"],
            TestKind::ErPressureDrop => &["dp_Pa"],
            TestKind::FlowVsControlPressure | TestKind::FlowVsField => &["q_m3s"],
        }
    }

    /// Whether an input column (`i_A` or `u_V`) is required. For `pressure_flow` the input is
    /// the condition `input_A` or `input_V` instead.
    pub fn needs_input_column(self) -> bool {
        !matches!(
            self,
            TestKind::PressureFlow
                | TestKind::FrequencyResponse
                | TestKind::ErPressureDrop
                | TestKind::FlowVsControlPressure
                | TestKind::FlowVsField
        )
    }

    /// The column that orders the rows and must be strictly increasing: `t_s` for time
    /// series, `f_Hz` for a frequency response (which has no time axis).
    pub fn axis_column(self) -> &'static str {
        match self {
            TestKind::FrequencyResponse => "f_Hz",
            _ => "t_s",
        }
    }

    /// Required numeric conditions of `[[run]]` (DATA.md table). `pressure_flow` also needs
    /// one of `input_A`, `input_V`; a 3-way `no_load_flow` also needs `edge`.
    pub fn required_conditions(self) -> &'static [&'static str] {
        match self {
            TestKind::NoLoadFlow => &["supply_pressure_Pa", "tank_pressure_Pa"],
            TestKind::BlockedLoadPressure | TestKind::InternalLeakage => &["supply_pressure_Pa"],
            TestKind::PressureFlow => &[],
            TestKind::LiftTrace => &["supply_pressure_Pa", "spring_preload_N"],
            TestKind::StepResponse => &["supply_pressure_Pa", "tank_pressure_Pa"],
            TestKind::FrequencyResponse => &[
                "supply_pressure_Pa",
                "tank_pressure_Pa",
                "input_A",
                "bias_A",
                "reference_frequency_Hz",
            ],
            TestKind::ErPressureDrop => &[],
            TestKind::FlowVsControlPressure => &["supply_pressure_Pa", "tank_pressure_Pa"],
            TestKind::FlowVsField => &[
                "supply_pressure_Pa",
                "tank_pressure_Pa",
                "Q0_m3s",
                "e_bias_kVmm",
            ],
        }
    }

    /// [`TestKind::required_columns`] for a unit of kind `kind`: the ER servovalve's
    /// `frequency_response` may leave `phase_deg` out (a paper states amplitudes only;
    /// docs/DATA-EXTENSIONS.md).
    pub fn required_columns_for(self, kind: DeviceKind) -> &'static [&'static str] {
        match (kind, self) {
            (DeviceKind::ServovalveEr, TestKind::FrequencyResponse) => &["f_Hz", "amplitude_dB"],
            _ => self.required_columns(),
        }
    }

    /// [`TestKind::required_conditions`] for a unit of kind `kind`: the ER servovalve's
    /// `frequency_response` is driven by fields, not a current (docs/DATA-EXTENSIONS.md).
    pub fn required_conditions_for(self, kind: DeviceKind) -> &'static [&'static str] {
        match (kind, self) {
            (DeviceKind::ServovalveEr, TestKind::FrequencyResponse) => &[
                "Q0_m3s",
                "e_bias_kVmm",
                "e_amp_kVmm",
                "reference_frequency_Hz",
            ],
            _ => self.required_conditions(),
        }
    }
}

/// What drives the valve.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub enum InputKind {
    /// `u_V`: amplifier voltage; the coil (MODEL.md 1.1) is simulated.
    Voltage,
    /// `i_A`: coil current; the coil is skipped.
    Current,
}

impl InputKind {
    /// The CSV column (`u_V`, `i_A`).
    pub fn column(self) -> &'static str {
        match self {
            InputKind::Voltage => "u_V",
            InputKind::Current => "i_A",
        }
    }

    /// The `[[run]]` condition for a fixed input (`input_V`, `input_A`).
    pub fn condition(self) -> &'static str {
        match self {
            InputKind::Voltage => "input_V",
            InputKind::Current => "input_A",
        }
    }
}

/// `[run.command]`: the input as commanded, held constant from each `t_s` to the next.
#[derive(Debug, Clone, Serialize)]
pub struct Command {
    pub t_s: Vec<f64>,
    pub kind: InputKind,
    pub values: Vec<f64>,
}

impl Command {
    /// Zero-order hold: the value of the last breakpoint at or before `t`; before the first
    /// breakpoint, the first value. `None` for an empty command.
    pub fn value_at(&self, t: f64) -> Option<f64> {
        let first = *self.values.first()?;
        let n = self.t_s.partition_point(|&ti| ti <= t);
        Some(if n == 0 { first } else { self.values[n - 1] })
    }
}

impl PartialEq for Command {
    fn eq(&self, o: &Self) -> bool {
        self.kind == o.kind
            && same_values(&self.t_s, &o.t_s)
            && same_values(&self.values, &o.values)
    }
}

/// One `[[run]]` with its table.
#[derive(Debug, Clone, Serialize)]
pub struct Run {
    pub id: String,
    pub test: TestKind,
    /// The CSV path relative to the dataset folder when not `runs/<id>.csv`.
    pub file: Option<String>,
    /// The tested edge (3-way valves).
    pub edge: Option<Edge3>,
    /// Every numeric key of the `[[run]]` table, canonical SI names.
    pub conditions: BTreeMap<String, f64>,
    /// Every other key of the `[[run]]` table, kept as written.
    pub extra: BTreeMap<String, toml::Value>,
    pub command: Option<Command>,
    pub table: Table,
}

impl PartialEq for Run {
    fn eq(&self, o: &Self) -> bool {
        self.id == o.id
            && self.test == o.test
            && self.file == o.file
            && self.edge == o.edge
            && same_maps(&self.conditions, &o.conditions)
            && self.extra == o.extra
            && self.command == o.command
            && self.table == o.table
    }
}

impl Run {
    /// A run with no conditions, no command and the given table.
    pub fn new(id: impl Into<String>, test: TestKind, table: Table) -> Self {
        Run {
            id: id.into(),
            test,
            file: None,
            edge: None,
            conditions: BTreeMap::new(),
            extra: BTreeMap::new(),
            command: None,
            table,
        }
    }

    /// The CSV path relative to the dataset folder.
    pub fn file_path(&self) -> String {
        self.file
            .clone()
            .unwrap_or_else(|| format!("runs/{}.csv", self.id))
    }

    /// A numeric condition by canonical name.
    pub fn condition(&self, name: &str) -> Option<f64> {
        self.conditions.get(name).copied()
    }

    pub fn supply_pressure_pa(&self) -> Option<f64> {
        self.condition("supply_pressure_Pa")
    }

    pub fn tank_pressure_pa(&self) -> Option<f64> {
        self.condition("tank_pressure_Pa")
    }

    pub fn spring_preload_n(&self) -> Option<f64> {
        self.condition("spring_preload_N")
    }

    /// The measured input column that drives the model. `u_V` when the run has it (a
    /// voltage-driven amplifier; an `i_A` column beside it is a measured coil current), else
    /// `i_A` (current-driven, MODEL.md 1.1: the coil is skipped).
    pub fn input(&self) -> Option<(InputKind, &[f64])> {
        [InputKind::Voltage, InputKind::Current]
            .into_iter()
            .find_map(|k| self.table.get(k.column()).map(|v| (k, v)))
    }

    /// The fixed input of a run that has no input column (`pressure_flow`): the condition
    /// `input_V`, else `input_A`.
    pub fn fixed_input(&self) -> Option<(InputKind, f64)> {
        [InputKind::Voltage, InputKind::Current]
            .into_iter()
            .find_map(|k| self.condition(k.condition()).map(|v| (k, v)))
    }

    /// The `t_s` column.
    pub fn t_s(&self) -> Option<&[f64]> {
        self.table.get("t_s")
    }
}

/// A run's measurements, column by column, SI units. Every column has `n_rows()` values.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct Table {
    pub columns: Vec<Column>,
}

impl Table {
    pub fn new() -> Self {
        Table::default()
    }

    /// Adds a column with a canonical name (chainable, for building datasets in code).
    pub fn with(mut self, name: impl Into<String>, values: Vec<f64>) -> Self {
        self.columns.push(Column::new(name, values));
        self
    }

    /// The values of a column by canonical name.
    pub fn get(&self, name: &str) -> Option<&[f64]> {
        self.column(name).map(|c| c.values.as_slice())
    }

    pub fn column(&self, name: &str) -> Option<&Column> {
        self.columns.iter().find(|c| c.name == name)
    }

    /// Canonical column names in file order.
    pub fn names(&self) -> Vec<&str> {
        self.columns.iter().map(|c| c.name.as_str()).collect()
    }

    /// Rows of the table (the length of the first column; 0 without columns).
    pub fn n_rows(&self) -> usize {
        self.columns.first().map_or(0, |c| c.values.len())
    }
}

/// One column. `NaN` marks a missing (empty) field of an optional column.
#[derive(Debug, Clone, Serialize)]
pub struct Column {
    /// Canonical SI name (`q_m3s`).
    pub name: String,
    pub values: Vec<f64>,
    /// The header as in the file (`q_lpm`); equal to `name` for columns built in code.
    pub source_name: String,
    /// The conversion applied on load, if any.
    pub conversion: Option<Conversion>,
}

impl Column {
    pub fn new(name: impl Into<String>, values: Vec<f64>) -> Self {
        let name = name.into();
        Column {
            source_name: name.clone(),
            name,
            values,
            conversion: None,
        }
    }
}

/// Two columns are equal when their canonical names and values are (bitwise, NaN = NaN): the
/// file's own header and the conversion are provenance of one load, not data.
impl PartialEq for Column {
    fn eq(&self, o: &Self) -> bool {
        self.name == o.name && same_values(&self.values, &o.values)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_round_trip() {
        for k in DeviceKind::ALL {
            assert_eq!(k.as_str().parse::<DeviceKind>(), Ok(k));
        }
        for t in TestKind::ALL {
            assert_eq!(t.as_str().parse::<TestKind>(), Ok(t));
        }
        assert!("lift"
            .parse::<TestKind>()
            .unwrap_err()
            .contains("lift_trace"));
        assert_eq!("AT".parse::<Edge3>(), Ok(Edge3::AT));
    }

    #[test]
    fn supported_tests() {
        assert!(DeviceKind::ServovalveThreeWay.supports(TestKind::NoLoadFlow));
        assert!(!DeviceKind::ServovalveThreeWay.supports(TestKind::BlockedLoadPressure));
        assert!(!DeviceKind::ServovalveThreeWay.supports(TestKind::LiftTrace));
        assert!(DeviceKind::ServovalveFourWay.supports(TestKind::BlockedLoadPressure));
        assert!(!DeviceKind::ServovalveFourWay.supports(TestKind::LiftTrace));
        assert!(DeviceKind::ValveDrive.supports(TestKind::LiftTrace));
        assert!(!DeviceKind::ValveDrive.supports(TestKind::NoLoadFlow));
        assert_eq!(DeviceKind::ValveDrive.supported_tests(), "lift_trace");
    }

    #[test]
    fn zero_order_hold() {
        let c = Command {
            t_s: vec![0.0, 0.002, 0.014],
            kind: InputKind::Voltage,
            values: vec![0.0, 10.0, -1.2],
        };
        assert_eq!(c.value_at(-1.0), Some(0.0));
        assert_eq!(c.value_at(0.0), Some(0.0));
        assert_eq!(c.value_at(0.001999), Some(0.0));
        assert_eq!(c.value_at(0.002), Some(10.0));
        assert_eq!(c.value_at(0.01), Some(10.0));
        assert_eq!(c.value_at(1.0), Some(-1.2));
        let empty = Command {
            t_s: vec![],
            kind: InputKind::Current,
            values: vec![],
        };
        assert_eq!(empty.value_at(0.0), None);
    }

    #[test]
    fn equality_is_bitwise_with_nan_as_missing() {
        let a = Column::new("y_m", vec![1.0, f64::NAN, 0.0]);
        let mut b = Column::new("y_m", vec![1.0, -f64::NAN, 0.0]);
        b.source_name = "y_mm".into();
        assert_eq!(a, b);
        let c = Column::new("y_m", vec![1.0, f64::NAN, -0.0]);
        assert_ne!(a, c);
        let d = Column::new("y_m", vec![1.0, 2.0, 0.0]);
        assert_ne!(a, d);
    }

    #[test]
    fn input_prefers_voltage_then_current() {
        let t = Table::new().with("i_A", vec![0.1]).with("u_V", vec![1.0]);
        let r = Run::new("a", TestKind::LiftTrace, t);
        assert_eq!(r.input().unwrap().0, InputKind::Voltage);
        let r = Run::new(
            "b",
            TestKind::NoLoadFlow,
            Table::new().with("i_A", vec![0.1]),
        );
        assert_eq!(r.input(), Some((InputKind::Current, &[0.1][..])));
        let mut r = Run::new("c", TestKind::PressureFlow, Table::new());
        assert_eq!(r.input(), None);
        r.conditions.insert("input_A".into(), 0.025);
        assert_eq!(r.fixed_input(), Some((InputKind::Current, 0.025)));
    }
}
