"""P_d, the agent's preferred observations (paper appendix A): the named terms of G_k, their switches, and
the terms that depend on the ego alone.

The preference distribution factorises into named terms, each an explicit log-probability (Gaussian
preferences over speed, lane position and acceleration; Bernoulli preferences over leaving the road and over
collision). Constants of the log-densities are dropped (they do not change the argmin). ``TERMS`` lists the
terms and their signs in G; every term has a switch (``SWITCHES``), so the paper's ablations (and ours) are
one flag.

Shapes: M candidates, T horizon steps.
"""

from __future__ import annotations

from dataclasses import dataclass

import jax.numpy as jnp

from aifdrive import config
from aifdrive.config import ranged
from aifdrive.world.params import EnvParams


@dataclass(frozen=True)
class Preferences:
    """P_d, the agent's preferred observations, as log-probabilities (nats)."""

    desired_speed_mps: float = ranged(12.0, 0.0, 50.0,
                                      doc="mean of the Gaussian speed preference (the paper's agent: 10, its start speed; "
                                          "at 12 ours matches the paper's agent, which speeds up past 12.5 m/s once its "
                                          "belief has decayed, its figure 4)")
    speed_std_mps: float = ranged(3.0, 0.0, 50.0, open_lo=True)
    goal_log_prob_per_m: float = ranged(-10.0, -1e4, 0.0,
                                        doc="log P_d per metre the horizon ends behind the desired-speed drive (cost-to-go)")
    lane_center_y_m: float = ranged(0.0, -10.0, 10.0)
    lane_std_m: float = ranged(1.0, 0.0, 10.0, open_lo=True)
    accel_lon_std_mps2: float = ranged(3.0, 0.0, 50.0, open_lo=True, doc="comfort")
    accel_lat_std_mps2: float = ranged(1.5, 0.0, 50.0, open_lo=True, doc="comfort")
    edge_margin_m: float = ranged(0.05, 0.0, 5.0, doc="footprint closer than this to a road edge counts as leaving it")
    edge_log_prob: float = ranged(-10.0, -1e6, 0.0, doc="log P_d(at the road edge)")
    collision_log_prob: float = ranged(-175.0, -1e6, 0.0,
                                       doc="log P_d(o_c = 1) (the paper's agent: -100; the dearer collision keeps the "
                                           "collision rate where the faster drive would raise it)")
    safety_margin_m: float = ranged(1.0, 0.0, 10.0, doc="soft collision ramps from 0 at collision_dist+margin to 1 at collision_dist")
    discount: float = ranged(0.97, 0.0, 1.0, open_lo=True, doc="gamma of G = sum_k gamma^k G_k")
    epistemic_weight: float = ranged(1.0, 0.0, 1e3, doc="1 is the paper's unweighted entropy")
    ped_term_stride: int = ranged(6, 1, 100, static=True,
                                  doc="evaluate the collision term every this many steps (the open-loop planners: 4; "
                                      "the contingency's pair work is about three open-loop evaluations)")
    epistemic_stride: int = ranged(12, 1, 100, static=True,
                                   doc="evaluate the visibility entropy every this many steps (the open-loop planners: 8)")
    use_progress: bool = ranged(True, static=True)
    use_lane: bool = ranged(True, static=True)
    use_edges: bool = ranged(True, static=True)
    use_comfort: bool = ranged(True, static=True)
    use_collision: bool = ranged(True, static=True)
    use_epistemic: bool = ranged(True, static=True)
    observation_aware: bool = ranged(True, static=True,
                                     doc="score each hypothesis's risk on the ego's reaction once it sees it "
                                         "(contingency EFE); False, with standing_prior off: the paper's open loop")
    reaction_delay_steps: int = ranged(3, 1, 100, static=True,
                                       doc="the reaction's first action is this many actions after the state in which a hypothesis is seen "
                                           "((d - 1) dt without braking)")
    margin_speed_mps: float = ranged(10.0, 0.0, 50.0, static=True,
                                     doc="observation-aware: below this ego speed the soft margin shrinks in proportion to the "
                                         "speed (the plan's at each step; on the reaction branch, the speed the brake starts from); 0: full margin")
    ahead_margin_m: float = ranged(4.0, 0.0, 20.0, open_lo=True,
                                   doc="with margin_speed_mps: the soft margin towards a pedestrian ahead of the footprint "
                                       "(blending to the speed's margin as the lateral gap grows to collision_dist_m)")
    standing_speed_mps: float = ranged(0.5, 0.0, 20.0,
                                       doc="with margin_speed_mps: a particle whose rollout moves across slower than this "
                                           "over a collision block stands (the ahead margin applies to it); "
                                           "as HypothesisParams.moving_speed_mps")
    ahead_absorbing: bool = ranged(False, static=True,
                                   doc="with margin_speed_mps: True, the ahead margin's o_c absorbs as a collision does; "
                                       "False, it is priced step by step (a stand-off preference), only the speed's "
                                       "margin absorbing")
    lane_free_ahead_m: float = ranged(15.0, 0.0, 100.0, static=True,
                                      doc="the lane term lapses while a standing particle in the ego lane is at most "
                                          "this far ahead of the footprint (and not yet passed); 0: never")
    lane_free_behind_m: float = ranged(2.0, 0.0, 100.0,
                                       doc="with lane_free_ahead_m: how far behind the footprint's rear the pedestrian "
                                           "still counts as not passed")
    standoff_flat: bool = ranged(True, static=True,
                                 doc="with ahead_absorbing off: the stand-off is a ramp on the longitudinal gap alone, "
                                     "flat across the pedestrian's path (fading over standoff_fade_m to the collision "
                                     "distance), so that sliding out of the path in front costs no more than staying")
    standoff_fade_m: float = ranged(0.25, 0.0, 10.0, open_lo=True, doc="with standoff_flat: the lateral fade")
    reveal_dist_m: float = ranged(0.5, 0.0, 10.0,
                                  doc="a pedestrian in view shows a hypothesis once it strays this far "
                                      "from the expected path")

    def __post_init__(self):
        if config.is_concrete(self):
            config.check_ranges(self)


config.register(Preferences)

# The paper's P_d where ours departs from it: the preferences of the paper's open-loop planner (the paper preset,
# active_inference.OPEN_LOOP), of the Reactive and rule-based baselines and of PPO-LSTM's shared reward, on the
# open-loop planners' 0.4 s grid (docs/experiments.md, "What speed and collision price for our agent?" and "Why a
# 0.6 s grid for our agent?")
PAPER_PREFERENCES = dict(desired_speed_mps=10.0, collision_log_prob=-100.0, ped_term_stride=4, epistemic_stride=8)

# G_k = sum of the named terms with these signs; G is summed in this order (float addition is not
# associative, so the order is part of the result). The epistemic term is +H, so it enters with -1.
# "contingency" (observation-aware planning) is <= 0: what being able to react to an observation saves.
TERMS = {"progress": +1, "lane": +1, "edges": +1, "comfort": +1, "collision": +1, "contingency": +1, "epistemic": -1}
# the Preferences field that turns each term on
SWITCHES = {**{name: f"use_{name}" for name in TERMS}, "contingency": "observation_aware"}


def gauss_nll(x, mean, std):
    """-log N(x; mean, std^2) without its constant."""
    return 0.5 * jnp.square((x - mean) / std)


def ego_terms(ego_xy_m, ego_v_mps, ego_a_mps2, prefs: Preferences, env: EnvParams) -> dict:
    """-log P_d(o_e) terms that depend on the ego alone. Inputs (M, T, 2) -> dict of (M, T)."""
    half_w = 0.5 * env.ego_width_m
    y = ego_xy_m[..., 1]
    gap = jnp.minimum(y - half_w - env.road_right_edge_y_m, env.road_left_edge_y_m - (y + half_w))
    at_edge = jnp.clip(1.0 - gap / jnp.maximum(prefs.edge_margin_m, 1e-6), 0.0, 1.0)
    # cost-to-go beyond the horizon: the distance the plan ends behind a drive at the desired speed
    # (towards the goal) is priced at its last step, so waiting, which resolves nothing, is not free;
    # being ahead earns nothing, so the term does not push the speed above the desired one
    horizon = ego_xy_m.shape[-2]
    x_ref_m = jnp.minimum(ego_xy_m[..., 0, 0] + prefs.desired_speed_mps * (horizon - 1) * env.dt_s, env.goal_x_m)
    to_go_m = jnp.maximum(x_ref_m - ego_xy_m[..., -1, 0], 0.0)
    last = jnp.arange(ego_xy_m.shape[-2]) == ego_xy_m.shape[-2] - 1
    return {
        "progress": gauss_nll(ego_v_mps[..., 0], prefs.desired_speed_mps, prefs.speed_std_mps)
        - prefs.goal_log_prob_per_m * to_go_m[..., None] * last,
        "lane": gauss_nll(y, prefs.lane_center_y_m, prefs.lane_std_m),
        "edges": -prefs.edge_log_prob * at_edge,
        "comfort": gauss_nll(ego_a_mps2[..., 0], 0.0, prefs.accel_lon_std_mps2)
        + gauss_nll(ego_a_mps2[..., 1], 0.0, prefs.accel_lat_std_mps2),
    }


def collision_log_probs(prefs: Preferences):
    """(log P_d(o_c = 1), log P_d(o_c = 0)); log P(0) = log(1 - e^{log P(1)})."""
    log_p1 = prefs.collision_log_prob
    return log_p1, jnp.log1p(-jnp.exp(jnp.minimum(log_p1, -1e-6)))

