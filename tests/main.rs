//! Integration tests: one binary, modules per capability.
mod common;
mod cli;
