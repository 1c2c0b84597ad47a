//! Integration tests: one binary, modules per capability.
mod browser;
mod cli;
mod common;
mod fit;
mod seeds;
mod sim;
