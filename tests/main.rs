//! Integration tests: one binary, modules per capability.
mod browser;
mod cli;
mod common;
mod diagnose;
mod fit;
mod seeds;
mod sim;
mod study;
