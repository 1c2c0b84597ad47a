//! # ehva-data: the dataset layout `ehva-dataset/1`
//!
//! Reads, validates and writes the folders described in `DATA.md` (`../shared/DATA.md`):
//! one `dataset.toml` and one CSV per run. Inside, everything is SI: lab units (`q_lpm`,
//! `p_bar`, `y_mm`, ...) are converted on load and the conversions are reported
//! ([`LoadReport`]). A bad dataset is refused with a [`DataError`] naming the file, and for
//! CSV problems the row (1-based line number, header = line 1) and the column.
//!
//! ```no_run
//! let (dataset, report) = ehva_data::load("datasets/bench-lift")?;
//! println!("{report}");
//! let run = dataset.run("p10_F210_modeA").unwrap();
//! let (_kind, u) = run.input().unwrap();
//! # Ok::<(), ehva_data::DataError>(())
//! ```
//!
//! ## Readings of DATA.md
//! Where DATA.md leaves a choice open, this crate decides as follows.
//! - Required keys: `format`, `name`, `[device]` with `kind`, at least one `[[run]]` with `id`
//!   and `test`, and the conditions the DATA.md test table lists (`supply_pressure_Pa`,
//!   `tank_pressure_Pa` for `no_load_flow`; `spring_preload_N` for `lift_trace`; `input_A` or
//!   `input_V` for `pressure_flow`; `edge` for a 3-way `no_load_flow`). `title` and `source`
//!   are optional; a missing `synthetic` means `false`.
//! - `name`, run ids are folder-safe (`[A-Za-z0-9._-]`, no leading dot); `file` must be a
//!   relative path inside the folder; two runs may not share a CSV.
//! - `edge` is only accepted on a `servovalve_3way`.
//! - Every non-numeric `[device]` key other than `kind` and `notes` is an error (DATA.md says
//!   parameters are numbers); every numeric `[[run]]` key is a condition and goes through the
//!   unit rules, so `supply_pressure_MPa` becomes `supply_pressure_Pa` and an unknown suffix
//!   there is an error too. Non-numeric `[[run]]` keys are kept in [`Run::extra`].
//! - Units convert by suffix whatever the quantity ([`units`]); every CSV column is numeric.
//! - The input column is `u_V` when present, else `i_A` ([`Run::input`]). A row is skipped when
//!   a required column or that input is empty; an empty optional field is NaN.
//! - `t_s`, where present, must strictly increase over the kept rows (empty `t_s` fields of an
//!   optional `t_s` column are left out of the check).
//! - A run left with no data rows is an error; so is a duplicate column after conversion
//!   (`y_mm` and `y_m` in one file).
//! - The reader stops at the first error.
//! - Extension: a dataset may declare itself an input set with the top-level key
//!   `inputs_only = true` (the seed figure inputs that `ehva simulate` drives the model with).
//!   Its runs may then leave out the measured columns ([`TestKind::measured_columns`]); every
//!   other rule holds. Fitting refuses such a dataset.

pub mod error;
pub mod model;
pub mod read;
pub mod report;
pub mod units;
pub mod write;

pub use error::DataError;
pub use model::{
    same_value, Column, Command, Dataset, Device, DeviceKind, Edge3, InputKind, Meta, Run, Table,
    TestKind, FORMAT,
};
pub use read::{load, load_with, LoadOptions};
pub use report::{ConversionNote, LoadReport, RunReport, Site, Skipped};
pub use units::{Conversion, UnitDef, UNITS};
pub use write::write;

#[cfg(test)]
mod fuzz;
#[cfg(test)]
mod tests;
