//! Integration tests: one binary, modules per capability.
mod cli;
mod common;
mod seeds;
mod sim;
