"""The discrete action: 0 is stop; ``1 + 5 * axis + bin`` moves on one axis by one bin."""

#: Axes in the loop's order (probe frame; translations, then rotations).
AXES = ("x", "y", "z", "rx", "ry", "rz")
#: Bins in the loop's order: -2 large negative .. +2 large positive, 0 no motion.
BINS = (-2, -1, 0, 1, 2)
#: Stop: the policy says the active goal is reached.
STOP = 0


def action(axis, bin):
    """The action index moving ``axis`` (a name of ``AXES`` or its index) by ``bin`` (-2..2)."""
    a = AXES.index(axis) if isinstance(axis, str) else int(axis)
    if not 0 <= a < len(AXES):
        raise ValueError(f"axis {axis!r}: expected one of {AXES} or 0..5")
    if bin not in BINS:
        raise ValueError(f"bin {bin!r}: expected one of {BINS}")
    return 1 + 5 * a + BINS.index(bin)


def describe(index):
    """``"stop"`` or ``(axis, bin)`` for an action index."""
    i = int(index)
    if i == STOP:
        return "stop"
    if not 0 < i < 1 + 5 * len(AXES):
        raise ValueError(f"action {index!r}: expected 0..{5 * len(AXES)}")
    return AXES[(i - 1) // 5], BINS[(i - 1) % 5]
