//! # ehva-model: where datasets meet physics
//!
//! The one layer between `ehva-data` (what a bench recorded) and `ehva-sim` (what the physics
//! says), on the solver core of `ehva-estimate`:
//!
//! * [`runmodel`]: the model builder (defaults, then `[device]`, then a parameter file, then
//!   each run's own settings), the required-conditions rule of every test kind, and the
//!   prediction of every device and test kind as named channels (the device seam: a device
//!   adds its file under `runmodel/` and one entry in the registry [`runmodel::device`]).
//! * [`datafit`]: the weighted least-squares problem of a dataset's runs and channels
//!   ([`datafit::DatasetProblem`]), noise weights, default free sets and the bound tables per
//!   device kind, held-out evaluation, and the JSON / parameter-file / report forms a fit is
//!   written in.
//! * [`builder`]: the model of a dataset and the caller's choices (defaults, then `[device]`,
//!   then a parameter file), the one path every command and study stage takes.
//! * [`paramfile`]: the one reader and writer of flat parameter files.

pub mod builder;
pub mod datafit;
pub mod paramfile;
pub mod runmodel;
