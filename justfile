# Convenience recipes; the README's commands do not need `just`.

default: test

# The quick-start main job on bundled data.
quickstart:
    cargo run --release -- run experiments/seed000-fig8.toml

# The residual gate over every study (what CI runs after the tests).
check:
    cargo run --release -- check experiments/

# Every test (what CI runs).
test:
    cargo test --workspace

# Formatting and lints, as CI expects them.
lint:
    cargo fmt --all --check
    cargo clippy --workspace --all-targets -- -D warnings

# Regenerate every shipped output under DIR (compare with `diff -r DIR/experiments experiments`).
regenerate DIR:
    cargo build --release
    bash experiments/regenerate.sh target/release/ehva {{DIR}}

# Validate every bundled dataset.
validate:
    for d in datasets/*/; do cargo run --release -q -- validate "$d" || exit 1; done

# Release benchmarks (figures go in BENCHMARKS.md).
bench:
    cargo bench -p ehva-sim
    cargo bench -p ehva-estimate
