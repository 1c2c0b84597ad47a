//! Integration tests: one binary, modules per capability.
mod browser;
mod cli;
mod common;
mod design;
mod diagnose;
mod double;
mod dynamic;
mod er;
mod fit;
mod progress;
mod seeds;
mod sim;
mod study;
