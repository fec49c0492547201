"""The latched mode logic (SPEC 6), one transition at a time."""

import numpy as np

from rsv_engine.control.modes import Mode, next_modes

C, R, CH, L = (int(m) for m in Mode)


def step(modes, h_en, energy, inside, trigger=1.0, full=4180.0):
    return next_modes(np.array(modes, dtype=np.int8), np.array(h_en, float), np.array(energy, float),
                      np.array(inside, bool), trigger_mv=trigger, full_mv=full)


def test_cover_returns_at_the_trigger_and_not_above_it():
    out = step([C, C, C], [1.0, 1.0 + 1e-9, -5.0], [3600.0] * 3, [False] * 3)
    assert out.tolist() == [R, C, R]


def test_return_charges_only_inside_the_disk():
    assert step([R, R], [0.0, 0.0], [3500.0, 3500.0], [True, False]).tolist() == [CH, R]


def test_charge_leaves_only_when_full():
    assert step([CH, CH, CH], [100.0] * 3, [4179.9, 4180.0, 4200.0], [True] * 3).tolist() == [CH, L, L]


def test_leave_covers_again_on_leaving_the_disk():
    assert step([L, L], [500.0, 500.0], [4200.0] * 2, [True, False]).tolist() == [L, C]


def test_latches_take_one_transition_per_step_and_ignore_other_modes_conditions():
    # A RETURN vehicle with h_en far below the trigger stays RETURN; a CHARGE vehicle pushed out of the disk
    # before it is full goes back to RETURN (it would drain outside, not charge); a LEAVE vehicle with a low
    # barrier does not jump to RETURN this step.
    out = step([R, CH, L], [-100.0, -100.0, -100.0], [3100.0, 3500.0, 3500.0], [False, False, False])
    assert out.tolist() == [R, R, C]
    # full and outside at once: LEAVE (then COVER on the next step), not RETURN
    assert step([CH], [100.0], [4190.0], [False]).tolist() == [L]
    # COVER with h_en <= trigger while inside the disk: RETURN now, CHARGE only at the next step.
    first = step([C], [0.0], [3500.0], [True])
    assert first.tolist() == [R]
    assert step(first, [0.0], [3500.0], [True]).tolist() == [CH]


def test_input_is_not_modified():
    modes = np.array([C, R], dtype=np.int8)
    next_modes(modes, np.array([0.0, 0.0]), np.array([3500.0, 3500.0]), np.array([True, True]),
               trigger_mv=1.0, full_mv=4180.0)
    assert modes.tolist() == [C, R]
