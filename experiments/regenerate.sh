#!/usr/bin/env bash
# regenerate.sh BIN OUT: regenerate every shipped output of the ehva repository with the ehva
# binary BIN, each written under OUT at its path in the repository, so that
#     diff -r OUT/experiments experiments; diff -r OUT/reports reports
# shows what moved. Run it from the repository root (datasets are referenced relative to it);
# nothing is written into the repository.
#
# What is regenerated (in this order; later steps read the OUT copies of earlier outputs):
#   experiments/FITS.md       the four `ehva fit` commands (stdout -> report*.txt)
#   experiments/DIAGNOSIS.md  the `ehva diagnose` commands (stdout -> diagnosis.txt), the
#                             stribeck fit, the model-choice fits of section 5 (stdout ->
#                             model-choice/<row>.txt) and the expected failure two-stage-cs3.32.txt
#   reports/<study>/          `ehva run experiments/<study>.toml --out OUT/reports/<study>`
#   reports/soft-seating/     `ehva design --study` on a copy of experiments/soft-seating.toml
#                             whose paths point at OUT (a design study names its own output
#                             folders; `ehva run --out` refuses it), last: it is slow
# Not regenerated (not made by the ehva binary): experiments/diagnosis-power.csv,
# diagnosis-false-alarms.csv, diagnosis-power.svg (cargo run --release -p ehva-diagnosis
# --example power), experiments/nominal/* (cargo run --release -p ehva-cli --example nominal),
# hand-written *.md, study/input TOMLs, model-choice/two-stage-{fix,start}.toml and
# two-stage-loop-grid.py.
#
# Environment:
#   DRY=1      print the commands (and the outputs they write), run nothing, write nothing
#   LIST=1     print the output paths (relative to OUT) the selected steps write, one a line
#   ONLY=RE    run only the steps whose name matches the extended regex RE (see LIST=1 / DRY=1)
#   SKIP=RE    skip the steps whose name matches RE (e.g. SKIP=soft-seating)
#   LOG=DIR    per-step stdout/stderr and scratch files (default: OUT.log, beside OUT)
#   VERBOSE=1  also show each command's stderr (progress lines) on the terminal
# Commands run one after the other (ehva uses every core). Each step prints a timestamped
# start and end line to stderr; a failing step is recorded and the rest still run; the exit
# status is 1 when any step failed (2 for bad usage). A step first removes its own outputs
# under OUT, so a failed step leaves its outputs missing rather than stale.

set -u -o pipefail

# q ARG...: the arguments as a shell would need them (quoted only where needed)
q() {
    local a out=""
    for a in "$@"; do
        if [[ -n $a && $a != *[!A-Za-z0-9_./:=,@%+-]* ]]; then out+="$a "; else out+="'${a//\'/\'\\\'\'}' "; fi
    done
    printf '%s' "${out% }"
}
die() { printf 'regenerate.sh: %s\n' "$*" >&2; exit 2; }
ts() { date '+%Y-%m-%d %H:%M:%S'; }
say() { printf '[%s] %s\n' "$(ts)" "$*" >&2; }

[ $# -eq 2 ] || die "usage: regenerate.sh BIN OUT   (run from the ehva repository root)"
BIN=$1
OUT=${2%/}
[ -n "$OUT" ] || die "OUT must not be /"
DRY=${DRY:-}
LIST=${LIST:-}
ONLY=${ONLY:-}
SKIP=${SKIP:-}
VERBOSE=${VERBOSE:-}

[ -f Cargo.toml ] && [ -d experiments ] && [ -d datasets ] && [ -d reports ] \
    || die "run from the ehva repository root (experiments/, datasets/, reports/ not found in $PWD)"
REPO=$(pwd -P)

case $BIN in
    */*) BIN=$(realpath -m -- "$BIN") ;;
    *) BIN=$(command -v -- "$BIN" || printf '%s' "$BIN") ;;
esac
if [ -z "$DRY$LIST" ]; then
    [ -x "$BIN" ] || die "BIN $BIN is not an executable"
fi

OUT=$(realpath -m -- "$OUT")
LOG=$(realpath -m -- "${LOG:-$OUT.log}")
for d in "$OUT" "$LOG"; do
    case "$d/" in
        "$REPO"/*) die "$d lies inside the repository $REPO; choose a folder outside it" ;;
    esac
    case $d in
        *[\"\\]* | *$'\n'*) die "$d: quotes, backslashes and newlines are not supported in OUT/LOG" ;;
    esac
done
case "$REPO/" in "$OUT"/*) die "OUT $OUT contains the repository" ;; esac
SCRATCH=$LOG/scratch

if [ -z "$DRY$LIST" ]; then
    mkdir -p "$OUT" "$LOG" "$SCRATCH" || die "cannot create $OUT or $LOG"
    say "ehva: $BIN ($("$BIN" --version 2>/dev/null || echo 'version unknown'))"
    say "repository: $REPO (git $(git -C "$REPO" rev-parse --short HEAD 2>/dev/null || echo '?')$(git -C "$REPO" diff --quiet HEAD 2>/dev/null || echo ', work tree modified'))"
    say "outputs: $OUT; logs: $LOG"
fi

FAILED=()
NRUN=0
START=$SECONDS

selected() {
    if [ -n "$ONLY" ] && ! [[ $1 =~ $ONLY ]]; then return 1; fi
    if [ -n "$SKIP" ] && [[ $1 =~ $SKIP ]]; then return 1; fi
    return 0
}

# step NAME STDOUT OUTS NEEDS -- COMMAND...
#   STDOUT  path under OUT that receives the command's stdout ("" = log only)
#   OUTS    space-separated paths under OUT the command writes (a trailing / = a folder)
#   NEEDS   space-separated paths under OUT the command reads (outputs of earlier steps)
#   EXPECT_FAIL=1 (variable) marks a command whose shipped output is its error (see cs3.32)
step() {
    local name=$1 so=$2 outs=$3 needs=$4
    shift 5
    selected "$name" || return 0
    local o
    if [ -n "$LIST" ]; then
        for o in $so $outs; do printf '%s\n' "$o"; done
        return 0
    fi
    if [ -n "$DRY" ]; then
        printf '# %s\n' "$name"
        q "$@"
        if [ -n "${EXPECT_FAIL:-}" ]; then
            printf '\n#   (expected to fail: its stderr error line(s) plus "(exit code N)" -> %s)' "$(q "$OUT/$so")"
        elif [ -n "$so" ]; then
            printf ' > %s' "$(q "$OUT/$so")"
        fi
        printf '\n'
        return 0
    fi
    NRUN=$((NRUN + 1))
    for o in $needs; do
        if [ ! -e "$OUT/$o" ]; then
            say "FAIL  $name: needs $OUT/$o (an earlier step's output), missing"
            FAILED+=("$name (missing input $o)")
            return 0
        fi
    done
    for o in $so $outs; do
        rm -rf -- "${OUT:?}/${o%/}"
        mkdir -p -- "$(dirname -- "$OUT/${o%/}")"
    done
    say "start $name: $(q "$@")"
    local t0=$SECONDS rc
    if [ -n "$VERBOSE" ]; then
        "$@" >"$LOG/$name.stdout" 2> >(tee "$LOG/$name.stderr" >&2)
        rc=$?
    else
        "$@" >"$LOG/$name.stdout" 2>"$LOG/$name.stderr"
        rc=$?
    fi
    local dt=$((SECONDS - t0))
    if [ -n "${EXPECT_FAIL:-}" ]; then
        # the shipped file is the error line(s) on stderr plus the exit code
        if [ "$rc" -ne 0 ] && grep -q '^error:' "$LOG/$name.stderr"; then
            { grep '^error:' "$LOG/$name.stderr"; printf '(exit code %d)\n' "$rc"; } >"$OUT/$so"
            say "done  $name in ${dt} s (failed as expected, exit $rc)"
        else
            say "FAIL  $name: expected an error, got exit $rc (log $LOG/$name.stderr)"
            FAILED+=("$name (expected failure did not happen, exit $rc)")
        fi
        return 0
    fi
    if [ "$rc" -ne 0 ]; then
        say "FAIL  $name: exit $rc after ${dt} s; last lines of $LOG/$name.stderr:"
        tail -n 5 "$LOG/$name.stderr" | sed 's/^/        /' >&2
        FAILED+=("$name (exit $rc)")
        return 0
    fi
    [ -z "$so" ] || cp -- "$LOG/$name.stdout" "$OUT/$so"
    local missing=""
    for o in $outs; do [ -e "$OUT/${o%/}" ] || missing="$missing $o"; done
    if [ -n "$missing" ]; then
        say "FAIL  $name: exit 0 but not written:$missing"
        FAILED+=("$name (not written:$missing)")
        return 0
    fi
    say "done  $name in ${dt} s"
}

E=experiments
O=$OUT/experiments

# ---------------------------------------------------------------- experiments/FITS.md
# The baseline chain: the valve from the flow bench, then the drive with that valve fixed.
step fit-flow $E/bench-flow-3way/report.txt \
    "$E/bench-flow-3way/fit.toml $E/bench-flow-3way/fit.json" "" -- \
    "$BIN" fit datasets/bench-flow-3way \
    --out "$O/bench-flow-3way/fit.toml" --json "$O/bench-flow-3way/fit.json"
step fit-lift $E/bench-lift/report.txt \
    "$E/bench-lift/fit.toml $E/bench-lift/fit.json" "$E/bench-flow-3way/fit.toml" -- \
    "$BIN" fit datasets/bench-lift --fix "$O/bench-flow-3way/fit.toml" --starts 8 \
    --out "$O/bench-lift/fit.toml" --json "$O/bench-lift/fit.json"
# The two checks: supply_line_loss on the flow bench, then supply_dynamics with that valve.
step fit-flow-supply_line_loss $E/bench-flow-3way/report-supply_line_loss.txt \
    "$E/bench-flow-3way/fit-supply_line_loss.toml $E/bench-flow-3way/fit-supply_line_loss.json" "" -- \
    "$BIN" fit datasets/bench-flow-3way --effects supply_line_loss \
    --out "$O/bench-flow-3way/fit-supply_line_loss.toml" \
    --json "$O/bench-flow-3way/fit-supply_line_loss.json"
step fit-lift-supply_dynamics $E/bench-lift/report-supply_dynamics.txt \
    "$E/bench-lift/fit-supply_dynamics.toml $E/bench-lift/fit-supply_dynamics.json" \
    "$E/bench-flow-3way/fit-supply_line_loss.toml" -- \
    "$BIN" fit datasets/bench-lift --fix "$O/bench-flow-3way/fit-supply_line_loss.toml" \
    --effects supply_dynamics \
    --out "$O/bench-lift/fit-supply_dynamics.toml" \
    --json "$O/bench-lift/fit-supply_dynamics.json"

# ---------------------------------------------------------------- experiments/DIAGNOSIS.md
# Top: the flow bench, the lift bench with the diagnosed valve fixed, the real valve
# (its fix.toml is a hand-written input: k_x = 0.01, read from the repository).
step diagnose-flow $E/bench-flow-3way/diagnosis.txt \
    "$E/bench-flow-3way/diagnosis.json $E/bench-flow-3way/diagnosis.toml" "" -- \
    "$BIN" diagnose datasets/bench-flow-3way \
    --json "$O/bench-flow-3way/diagnosis.json" --out "$O/bench-flow-3way/diagnosis.toml"
step diagnose-lift $E/bench-lift/diagnosis.txt \
    "$E/bench-lift/diagnosis.json $E/bench-lift/diagnosis.toml" "$E/bench-flow-3way/diagnosis.toml" -- \
    "$BIN" diagnose datasets/bench-lift --fix "$O/bench-flow-3way/diagnosis.toml" \
    --json "$O/bench-lift/diagnosis.json" --out "$O/bench-lift/diagnosis.toml"
step diagnose-real $E/real-servovalve-5329/diagnosis.txt \
    "$E/real-servovalve-5329/diagnosis.json $E/real-servovalve-5329/diagnosis.toml" "" -- \
    "$BIN" diagnose datasets/real-servovalve-5329 --fix $E/real-servovalve-5329/fix.toml \
    --json "$O/real-servovalve-5329/diagnosis.json" --out "$O/real-servovalve-5329/diagnosis.toml"
# Section 4: bench-lift-double (the stribeck fit ships only its --out; its stdout goes to the log).
step diagnose-double $E/bench-lift-double/diagnosis.txt \
    "$E/bench-lift-double/diagnosis.json $E/bench-lift-double/diagnosis.toml" "" -- \
    "$BIN" diagnose datasets/bench-lift-double \
    --json "$O/bench-lift-double/diagnosis.json" --out "$O/bench-lift-double/diagnosis.toml"
step fit-double-stribeck "" "$E/bench-lift-double/stribeck.toml" "" -- \
    "$BIN" fit datasets/bench-lift-double --effects stribeck_friction \
    --out "$O/bench-lift-double/stribeck.toml"
# Section 5: bench-servovalve-dynamics.
step diagnose-dynamics $E/bench-servovalve-dynamics/diagnosis.txt \
    "$E/bench-servovalve-dynamics/diagnosis.json $E/bench-servovalve-dynamics/diagnosis.toml" "" -- \
    "$BIN" diagnose datasets/bench-servovalve-dynamics --effects spool_friction,hysteresis,flapper_null_bias \
    --starts 0 --json "$O/bench-servovalve-dynamics/diagnosis.json" \
    --out "$O/bench-servovalve-dynamics/diagnosis.toml"
# Section 5, model choice (the DS/MC/TR block): outputs in model-choice/, stdout -> <row>.txt.
# two-stage-fix.toml and two-stage-start.toml are hand-written inputs read from the repository.
DS=datasets/bench-servovalve-dynamics
MC=$E/bench-servovalve-dynamics/model-choice
OMC=$OUT/$MC
TR=p30_i025,p30_i100,fr_p30_a005,fr_p30_a025
step mc-reduced $MC/reduced.txt "$MC/reduced.json $MC/reduced.toml" "" -- \
    "$BIN" fit $DS --servovalve reduced --runs $TR --free k_x,w_v,z_v,K_PA,K_BT \
    --starts 0 --no-profile --json "$OMC/reduced.json" --out "$OMC/reduced.toml"
step mc-two-stage $MC/two-stage.txt "$MC/two-stage.json $MC/two-stage.toml" "" -- \
    "$BIN" fit $DS --servovalve two-stage --runs $TR --free chi,k_phi,c_phi,xi,c_s,K_PA \
    --fix $MC/two-stage-fix.toml --params $MC/two-stage-start.toml \
    --bounds chi=1:1000,k_phi=1e6:1e10,c_phi=1e-3:1,xi=1:1e6,c_s=0.1:1000,K_PA=1e-4:1e-2 \
    --starts 0 --no-profile --json "$OMC/two-stage.json" --out "$OMC/two-stage.toml"
step mc-flapper-nozzle $MC/flapper-nozzle.txt "$MC/flapper-nozzle.json $MC/flapper-nozzle.toml" "" -- \
    "$BIN" fit $DS --runs $TR --free c_dm,c_phi,k_a \
    --starts 0 --no-profile --json "$OMC/flapper-nozzle.json" --out "$OMC/flapper-nozzle.toml"
step mc-flapper-nozzle-hysteresis $MC/flapper-nozzle-hysteresis.txt \
    "$MC/flapper-nozzle-hysteresis.json $MC/flapper-nozzle-hysteresis.toml" "" -- \
    "$BIN" fit $DS --runs $TR --effects hysteresis --free c_dm,c_phi,k_a --starts 0 --no-profile \
    --json "$OMC/flapper-nozzle-hysteresis.json" --out "$OMC/flapper-nozzle-hysteresis.toml"
# two-stage-cs3.32.txt: the two-stage command started from two-stage-start.toml with c_s = 3.32
# instead of 30 fails at once; the shipped file is its `error:` line plus "(exit code N)".
# Its --json/--out go to the scratch folder (a failed fit writes nothing).
CS_START=$SCRATCH/two-stage-start-cs3.32.toml
if [ -z "$DRY$LIST" ] && selected mc-two-stage-cs3.32; then
    sed 's/^c_s = 30\.0$/c_s = 3.32/' $MC/two-stage-start.toml >"$CS_START"
    grep -q '^c_s = 3\.32$' "$CS_START" || say "warning: $MC/two-stage-start.toml has no line 'c_s = 30.0'; the cs3.32 start is not what DIAGNOSIS.md describes"
elif [ -n "$DRY" ] && selected mc-two-stage-cs3.32; then
    printf '# (%s = %s with c_s = 30.0 -> 3.32)\n' "$CS_START" "$MC/two-stage-start.toml"
fi
EXPECT_FAIL=1 step mc-two-stage-cs3.32 $MC/two-stage-cs3.32.txt "" "" -- \
    "$BIN" fit $DS --servovalve two-stage --runs $TR --free chi,k_phi,c_phi,xi,c_s,K_PA \
    --fix $MC/two-stage-fix.toml --params "$CS_START" \
    --bounds chi=1:1000,k_phi=1e6:1e10,c_phi=1e-3:1,xi=1:1e6,c_s=0.1:1000,K_PA=1e-4:1e-2 \
    --starts 0 --no-profile --json "$SCRATCH/two-stage-cs3.32.json" --out "$SCRATCH/two-stage-cs3.32.toml"
# (DIAGNOSIS.md's `ehva simulate ... --out /tmp/mc13fit` is an example, not a shipped output.)

# ---------------------------------------------------------------- reports/<study>/
# `ehva run STUDY --out DIR` writes the report folder DIR itself (default reports/<study>).
# The study path is passed as experiments/<study>.toml: results.json and manifest.json record it.
STUDIES="seed000-fig6 seed000-fig8 seed001-table2 seed001-double seed002-er seed003-figs
bench-lift-double bench-lift-diagnosis real-servovalve-5329"
for s in $STUDIES; do
    step study-$s "" "reports/$s/" "" -- "$BIN" run $E/$s.toml --out "$OUT/reports/$s"
done
if [ -z "$LIST" ]; then
    for f in $E/*.toml; do
        s=$(basename "$f" .toml)
        case " $(echo $STUDIES) soft-seating " in
            *" $s "*) ;;
            *) say "warning: $f is not in regenerate.sh's study list (not run)" ;;
        esac
    done
fi

# ---------------------------------------------------------------- reports/soft-seating/ (slow, last)
# A design study (ehva-design/1) names its own folders (out, report; relative to the file, and
# they win over the command line), so it runs from a copy in the scratch folder whose five
# paths are absolute: the dataset in the repository, the fit files (FITS.md outputs) and the
# output folders under OUT. Everything else in the file is copied as is.
SS_STUDY=$SCRATCH/soft-seating.toml
write_soft_seating() {
    local line ok=0
    while IFS= read -r line || [ -n "$line" ]; do
        case $line in
            'dataset = "../datasets/bench-lift"')
                printf 'dataset = "%s"\n' "$REPO/datasets/bench-lift"; ok=$((ok + 1)) ;;
            'fix = "bench-lift/fit-supply_dynamics.toml"')
                printf 'fix = "%s"\n' "$OUT/experiments/bench-lift/fit-supply_dynamics.toml"; ok=$((ok + 1)) ;;
            'uncertainty = ["bench-flow-3way/fit-supply_line_loss.toml"]')
                printf 'uncertainty = ["%s"]\n' "$OUT/experiments/bench-flow-3way/fit-supply_line_loss.toml"; ok=$((ok + 1)) ;;
            'out = "../reports/soft-seating/commands"')
                printf 'out = "%s"\n' "$OUT/reports/soft-seating/commands"; ok=$((ok + 1)) ;;
            'report = "../reports/soft-seating"')
                printf 'report = "%s"\n' "$OUT/reports/soft-seating"; ok=$((ok + 1)) ;;
            dataset\ =* | fix\ =* | uncertainty\ =* | out\ =* | report\ =*)
                printf 'regenerate.sh: unexpected path line in %s: %s\n' "$E/soft-seating.toml" "$line" >&2
                return 1 ;;
            *) printf '%s\n' "$line" ;;
        esac
    done <$E/soft-seating.toml
    [ "$ok" -eq 5 ] || { printf 'regenerate.sh: %s: expected its 5 path lines, found %d\n' "$E/soft-seating.toml" "$ok" >&2; return 1; }
}
if selected design-soft-seating; then
    if [ -n "$DRY" ]; then
        printf '# (%s = %s with its paths rewritten:)\n' "$SS_STUDY" "$E/soft-seating.toml"
        write_soft_seating | grep -E '^(dataset|fix|uncertainty|out|report) =' | sed 's/^/#   /'
    elif [ -z "$LIST" ] && ! write_soft_seating >"$SS_STUDY"; then
        FAILED+=("design-soft-seating (study copy)")
        SKIP_SS=1
    fi
fi
if [ -z "${SKIP_SS:-}" ]; then
    step design-soft-seating "" "reports/soft-seating/ reports/soft-seating/commands/" \
        "$E/bench-lift/fit-supply_dynamics.toml $E/bench-flow-3way/fit-supply_line_loss.toml" -- \
        "$BIN" design --study "$SS_STUDY"
fi

# ---------------------------------------------------------------- summary
[ -z "$DRY$LIST" ] || exit 0
say "finished $NRUN steps in $((SECONDS - START)) s; outputs in $OUT, logs in $LOG"
if [ ${#FAILED[@]} -gt 0 ]; then
    say "${#FAILED[@]} step(s) failed:"
    for f in "${FAILED[@]}"; do printf '        %s\n' "$f" >&2; done
    exit 1
fi
say "all steps succeeded; compare with: diff -r $OUT/experiments $REPO/experiments; diff -r $OUT/reports $REPO/reports"
exit 0
