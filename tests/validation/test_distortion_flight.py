"""Lens distortion end to end (issue 21), lockstep flights through the real stack: the sim renders a
wide-angle lens (``--distortion``), the detector fits the tag in the undistorted image, the
controller undistorts the corners. The same flight with ``ibvs controller --ignore-distortion``
ends measurably off: the lens is not a detail.

Measured (small case, default profile, ground truth at the result): pinhole 1.20 mm, lens 1.22 mm,
lens ignored 6.38 mm (bench/flight.py --distortion-compare, docs/validation.md)."""

from __future__ import annotations

from services.common.cli_session import cli_node
from services.task_cli.flight import THESIS_SCENARIOS, fly
from services.task_cli.stack import Stack, StackConfig

LENS = "plumb_bob:-0.3,0.09,0,0,0"


def small_flight(controller_args: tuple[str, ...] = ()):
    cfg = StackConfig(mode="lockstep", driver_args=("--distortion", LENS), controller_args=controller_args,
                      log_level="WARNING")
    with Stack(cfg) as stack, cli_node(stack.settings, "lens") as node:
        sc = THESIS_SCENARIOS["small"]
        return fly(node, sc, goal=sc.goal(timeout_s=30.0), hold_s=0.2)


def test_distorted_lens_flight_succeeds_and_ignoring_the_lens_ends_worse() -> None:
    lens = small_flight()
    assert lens.status == "SUCCEEDED", lens.message
    assert lens.final_position_error_mm is not None and lens.final_position_error_mm < 3.0
    ignored = small_flight(("--ignore-distortion",))
    assert ignored.final_position_error_mm is not None, ignored.message
    # deterministic (lockstep): 6.38 against 1.22 mm; 2 mm is far from both
    assert ignored.final_position_error_mm - lens.final_position_error_mm > 2.0, (lens, ignored)
