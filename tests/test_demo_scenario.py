"""The demo's targets are the offline session's: ``gcs-tracker demo`` replays the scenario
``gcs-tracker simulate`` flies for the same seed and duration, at every ``--speed``."""

from __future__ import annotations

import numpy as np
import pytest

from gcs_tracker.sim.scenarios import make_scenario, recordings
from gcs_tracker.tools import replay
from gcs_tracker.tools.demo import TRACKING_TIMEOUT_S, DemoOptions, replay_args


def _plan(opts: DemoOptions) -> replay.ReplayPlan:
    """The plan the demo's replay builds, from the arguments the demo gives it."""
    args = replay.build_parser().parse_args(replay_args(opts))
    return replay.build_plan(args.scenario, args.seed, rogue=args.rogue,
                             duration_s=args.duration_s, source=args.source,
                             rate_hz=args.gps_rate_hz, noise_m=args.gps_noise_m,
                             tail_s=args.tail_s)  # fmt: skip


@pytest.mark.parametrize(("kind", "source"), [("bike", "real"), ("walk", "synthetic")])
def test_the_demo_replays_the_offline_scenario_at_every_speed(kind: str, source: str) -> None:
    duration_s, seed = 60.0, 0
    # gcs-tracker simulate's scenario: the first child of SeedSequence(seed)
    traces = recordings(kind, source)
    rng = np.random.default_rng(np.random.SeedSequence(seed).spawn(2)[0])
    offline = make_scenario(kind, rng, duration_s=duration_s, rogue=True, traces=traces)
    expected = offline.pos_m - offline.pos_m[:, 0, :].mean(axis=0)  # the replay recentres
    n = offline.t_s.size
    for speed in (1.0, 2.0, 4.0):
        opts = DemoOptions(duration_s=duration_s, speed=speed, scenario=kind, seed=seed,
                           rogue=True, source=source)  # fmt: skip
        plan = _plan(opts)
        assert plan.source == offline.source
        assert plan.rogue == offline.rogue
        np.testing.assert_allclose(plan.truth_pos_m[:, :n], expected, atol=1e-9)
        # and the targets go on through the take-off allowance
        assert plan.t_truth_s[-1] == pytest.approx(duration_s + TRACKING_TIMEOUT_S * speed)
        assert plan.t_fix_s[-1] == pytest.approx(duration_s + TRACKING_TIMEOUT_S * speed)
