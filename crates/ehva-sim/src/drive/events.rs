//! Mode switching of MODEL.md 3.2: which event functions each mode watches, their location on
//! the dense output of an accepted step, and the state reset applied at each.
//!
//! Every event function `g` is oriented so that the event fires when `g` goes from negative to
//! non-negative. Each step's dense output is sampled at quarter steps; the first sign change is
//! refined by the Illinois method of [`crate::roots`] to 1e-13 s and the event placed on the
//! trigger side. A state reset puts the new mode exactly on its boundary (`g = 0`); the next
//! step then looks for `g` moving away (by halving towards the start) before it accepts a
//! crossing, so a valve that leaves the stop and comes back within a fraction of a step is
//! still seen.

use super::model::{Contact, Drive, Regime};
use super::{Event, EventKind, Mode};
use crate::integrate::{Step, Vector, NMAX};
use crate::roots::{illinois, Illinois, Pick};

/// What an event function watches.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Trigger {
    /// `seated`: `A p_A + m g - F_0 - F_g` becomes positive.
    SeatedRelease,
    /// `together`, rigid seat: `y` reaches 0 moving up.
    Seat,
    /// `together`: `y` reaches `y_pmax` moving down.
    Stop,
    /// `at_stop`: `A p_A + m g - F_0 - k y_pmax - F_g` becomes negative.
    StopRelease,
    /// `separated`: `y` returns to `y_pmax` moving up.
    Rejoin,
    /// `together`, compliant seat: `y` becomes positive (the valve leaves seat contact).
    ContactLost,
    /// `together`, compliant seat: `y` becomes negative (seat contact starts).
    ContactMade,
    /// `together`, pressed into the compliant seat: the contact force falls to zero.
    ForceZero,
    /// `together`, below the seat but released: the contact force would push again.
    ForceBack,
}

const SAMPLES: usize = 4;

/// Event location on `[ta, tb]` with `g(ta) < 0 <= g(tb)`: the bracket closes to 1e-13 s and
/// the event lands on its trigger side (`g >= 0`).
const EVENT_ROOT: Illinois = Illinois {
    tol_x: 1e-13,
    tol_f: 0.0,
    pick: Pick::SideOfB,
};

fn triggers(r: Regime, rigid: bool) -> &'static [Trigger] {
    match r.mode {
        Mode::Seated => &[Trigger::SeatedRelease],
        Mode::Together if rigid => &[Trigger::Seat, Trigger::Stop],
        // (ContactLost before ForceZero: with c_st = 0 both fire together, at y = 0)
        Mode::Together => match r.contact {
            Contact::Free => &[Trigger::ContactMade, Trigger::Stop],
            Contact::Pressed => &[Trigger::ContactLost, Trigger::ForceZero],
            Contact::Released => &[Trigger::ContactLost, Trigger::ForceBack],
        },
        Mode::AtStop => &[Trigger::StopRelease],
        Mode::Separated => &[Trigger::Rejoin],
    }
}

/// The oriented event function.
pub(crate) fn g(d: &Drive, tr: Trigger, t: f64, s: &Vector) -> f64 {
    let y = s[d.lay.y];
    match tr {
        Trigger::SeatedRelease => d.rest_force(s, 0.0, d.pcyl_at(t)),
        Trigger::Seat | Trigger::ContactMade => -y,
        Trigger::ContactLost => y,
        Trigger::Stop => y - d.y_pmax,
        Trigger::StopRelease => -d.rest_force(s, d.y_pmax, d.pcyl_at(t)),
        Trigger::Rejoin => d.y_pmax - y,
        Trigger::ForceZero => -d.contact_force(y, s[d.lay.v]).unwrap_or(0.0),
        Trigger::ForceBack => d.contact_force(y, s[d.lay.v]).unwrap_or(0.0),
    }
}

/// The earliest event inside `step` (time on the trigger side), if any. `fired` is the trigger
/// that has just been applied at `step.t0` (it sits on its own boundary, moving into its
/// trigger side, and must not fire again before it has left it).
pub(crate) fn detect(
    d: &Drive,
    r: Regime,
    step: &Step,
    fired: Option<Trigger>,
) -> Option<(Trigger, f64)> {
    let mut buf = [0.0; NMAX];
    let mut best: Option<(Trigger, f64)> = None;
    let (t0, t1) = (step.t0, step.t1);
    for &tr in triggers(r, d.rigid_seat()) {
        let mut gat = |t: f64| {
            step.eval(t, &mut buf);
            g(d, tr, t, &buf)
        };
        let mut ta = t0;
        let mut ga = gat(t0);
        if ga == 0.0 && fired == Some(tr) {
            ga = f64::MIN_POSITIVE; // not armed until it has been below zero
        }
        let mut found = None;
        for k in 1..=SAMPLES {
            let tb = if k == SAMPLES {
                t1
            } else {
                t0 + (t1 - t0) * (k as f64 / SAMPLES as f64)
            };
            let gb = gat(tb);
            if k == 1 && ga == 0.0 {
                // Started on the boundary (just reset): find where g has moved below zero.
                if gb >= 0.0 {
                    let mut tm = tb;
                    let mut moved = false;
                    for _ in 0..60 {
                        tm = t0 + 0.5 * (tm - t0);
                        if tm <= t0 {
                            break;
                        }
                        let gm = gat(tm);
                        if gm < 0.0 {
                            ta = tm;
                            ga = gm;
                            moved = true;
                            break;
                        }
                    }
                    if !moved {
                        if gb > 0.0 {
                            // Never left the trigger side: the event holds from the start.
                            found = Some(t0);
                            break;
                        }
                        ta = tb;
                        ga = gb;
                        continue;
                    }
                } else {
                    ta = tb;
                    ga = gb;
                    continue;
                }
            }
            if ga < 0.0 && gb >= 0.0 {
                found = Some(illinois(|t| (gat(t), ()), (ta, ga, ()), (tb, gb, ()), &EVENT_ROOT).0);
                break;
            }
            ta = tb;
            ga = gb;
        }
        if let Some(te) = found {
            if best.is_none_or(|(_, tb)| te < tb) {
                best = Some((tr, te));
            }
        }
    }
    best
}

/// Applies the switching rule of `tr` at `t` to state `s` (MODEL.md 3.2): records events,
/// resets the state, returns the new regime. Then applies the entry rules of the new mode (a
/// force release that already holds switches on at once).
pub(crate) fn apply(
    d: &Drive,
    tr: Trigger,
    t: f64,
    s: &mut Vector,
    events: &mut Vec<Event>,
) -> Regime {
    let (ky, kv) = (d.lay.y, d.lay.v);
    let v = s[kv];
    let push = |events: &mut Vec<Event>, kind, velocity_m_s| {
        events.push(Event {
            t_s: t,
            kind,
            velocity_m_s,
        })
    };
    let free = |mode| Regime {
        mode,
        contact: Contact::Free,
    };
    let r = match tr {
        Trigger::SeatedRelease => {
            push(events, EventKind::Opening, 0.0);
            free(Mode::Together)
        }
        Trigger::Seat => {
            // rigid seat: the valve stops (no restitution; MODEL.md 3.2)
            push(events, EventKind::Seating, v);
            s[ky] = 0.0;
            s[kv] = 0.0;
            free(Mode::Seated)
        }
        Trigger::Stop => {
            push(events, EventKind::PistonStop, v);
            s[ky] = d.y_pmax;
            if v > d.v_rest && d.dbl.is_none() {
                // the piston stops; the valve goes on alone at the same speed (single-acting
                // only: in 3.4 piston and valve are one body, the stop impact is plastic)
                push(events, EventKind::Separation, v);
                free(Mode::Separated)
            } else {
                s[kv] = 0.0;
                free(Mode::AtStop)
            }
        }
        Trigger::StopRelease => {
            push(events, EventKind::StopRelease, 0.0);
            free(Mode::Together)
        }
        Trigger::Rejoin => {
            // plastic impact with the resting piston: momentum m_v v shared by m
            push(events, EventKind::Rejoin, v);
            s[ky] = d.y_pmax;
            let v_new = d.m_v * v / d.m;
            if v_new.abs() <= d.v_rest {
                s[kv] = 0.0;
                free(Mode::AtStop)
            } else {
                s[kv] = v_new;
                free(Mode::Together)
            }
        }
        Trigger::ContactLost => {
            push(events, EventKind::Opening, v);
            s[ky] = 0.0;
            free(Mode::Together)
        }
        Trigger::ContactMade => {
            push(events, EventKind::Seating, v);
            s[ky] = 0.0;
            Regime {
                mode: Mode::Together,
                contact: Contact::Pressed,
            }
        }
        Trigger::ForceZero => Regime {
            mode: Mode::Together,
            contact: Contact::Released,
        },
        Trigger::ForceBack => Regime {
            mode: Mode::Together,
            contact: Contact::Pressed,
        },
    };
    entry(d, r, t, s, events)
}

/// Entry rules: a mode whose release condition already holds is left at once.
pub(crate) fn entry(
    d: &Drive,
    r: Regime,
    t: f64,
    s: &mut Vector,
    events: &mut Vec<Event>,
) -> Regime {
    let together = Regime {
        mode: Mode::Together,
        contact: Contact::Free,
    };
    match r.mode {
        Mode::Seated if d.rest_force(s, 0.0, d.pcyl_at(t)) > 0.0 => {
            events.push(Event {
                t_s: t,
                kind: EventKind::Opening,
                velocity_m_s: 0.0,
            });
            together
        }
        Mode::AtStop if d.rest_force(s, d.y_pmax, d.pcyl_at(t)) < 0.0 => {
            events.push(Event {
                t_s: t,
                kind: EventKind::StopRelease,
                velocity_m_s: 0.0,
            });
            together
        }
        _ => r,
    }
}

/// Holds the frozen coordinates of the resting modes exactly (the integrator keeps them to
/// rounding anyway: their derivatives are zero).
#[inline]
pub(crate) fn pin(d: &Drive, mode: Mode, s: &mut Vector) {
    match mode {
        Mode::Seated => {
            s[d.lay.y] = 0.0;
            s[d.lay.v] = 0.0;
        }
        Mode::AtStop => {
            s[d.lay.y] = d.y_pmax;
            s[d.lay.v] = 0.0;
        }
        _ => {}
    }
}
