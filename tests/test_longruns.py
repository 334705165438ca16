"""hogan_lab.stability.longruns: what a cell's long runs say, in the criterion's labels and thresholds."""
from hogan_lab.stability.criterion import FORCE_OSC_MAX, MIN_LOSSES, OSC_FREE_MAX_M
from hogan_lab.stability.longruns import _g, long_label, select


def test_long_label_uses_the_criterions_thresholds():
    quiet = {"circle_error": "", "free_osc_late_m": "0.0004", "press_error": "", "losses_late": "0",
             "ripple_late": "0.01"}
    assert long_label(quiet) == "stable"
    assert long_label({**quiet, "free_osc_late_m": str(OSC_FREE_MAX_M * 1.5)}) == "divergent"
    assert long_label({**quiet, "circle_error": "physics state not finite"}) == "divergent"
    assert long_label({**quiet, "losses_late": str(MIN_LOSSES)}) == "chattering"
    assert long_label({**quiet, "losses_late": str(MIN_LOSSES - 1)}) == "stable"
    assert long_label({**quiet, "ripple_late": str(FORCE_OSC_MAX * 1.1)}) == "chattering"
    # a press-only study has no circle numbers: its free motion counts as quiet
    assert long_label({"press_error": "", "losses_late": "0", "ripple_late": "0.0"}) == "stable"


def test_select_takes_the_disagreements_on_stable_or_not():
    rows = [{"task": "circle", "label": "stable", "predicted": "chattering"},
            {"task": "circle", "label": "chattering", "predicted": "divergent"},  # both not stable: agree
            {"task": "circle", "label": "stable", "predicted": "stable"},
            {"task": "probe", "label": "stable", "predicted": "divergent"},       # not the circle
            {"task": "circle", "label": "stable", "predicted": ""}]               # a plugin: no prediction
    assert select(rows, "disagree") == rows[:1]
    assert select(rows, "agree") == rows[1:3]
    assert _g("65.67") == "65.67" and _g("1000.0") == "1000" and _g("") == "0"
