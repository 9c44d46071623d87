"""Every constant of the world, with units and defaults (paper appendix B, and our documented choices).

``EnvParams`` is a frozen dataclass registered as a JAX pytree: every numeric field is a leaf, so a
sweep can ``vmap`` over parameters. Constructing it with plain Python numbers validates every field
and raises ``ValueError`` naming the parameter and its allowed range, before any compute starts.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from aifdrive import config
from aifdrive.config import ranged

# Behaviour modes of the pedestrian (paper appendix B). Ids are what the world state carries.
MODES = ("hesitant", "deceptive_accelerating", "turning_back", "sudden_stop", "sudden_appearance")
HESITANT, DECEPTIVE, TURNING_BACK, SUDDEN_STOP, SUDDEN_APPEARANCE = range(5)
RANDOM = 5  # one of the five, uniformly, per episode
NONE = 6  # no pedestrian: the empty road
MAX_OBS_LATENCY_STEPS = 10  # the detection history the world state keeps (world.sensor.DetectionHistory)
MODE_NAMES = MODES + ("random", "none")
MODE_IDS = {name: i for i, name in enumerate(MODE_NAMES)}


def mode_id(mode: str | int) -> int:
    """Mode name (or id) -> id, with a clear error for an unknown mode."""
    if isinstance(mode, str):
        if mode not in MODE_IDS:
            raise ValueError(f"mode must be one of {', '.join(MODE_NAMES)}; got {mode!r}")
        return MODE_IDS[mode]
    if isinstance(mode, int) and not isinstance(mode, bool) and 0 <= mode < len(MODE_NAMES):
        return mode
    raise ValueError(f"mode must be one of {', '.join(MODE_NAMES)} (or an id 0-{len(MODE_NAMES) - 1}); got {mode!r}")


_f = ranged


@dataclass(frozen=True)
class EnvParams:
    """World parameters. Positions in the road frame: x along the road (ego drives +x), y to the left."""

    mode: int = field(default=RANDOM, metadata={"range": (0, len(MODE_NAMES) - 1), "doc": "behaviour mode id"})
    # time
    dt_s: float = _f(0.1, 0.0, 1.0, open_lo=True, doc="simulation step")
    max_steps: int = field(default=150, metadata={"range": (1, 100_000), "doc": "truncation horizon"})
    # ego (appendix B) and its limits (ours)
    ego_length_m: float = _f(4.5, 0.0, 20.0, open_lo=True)
    ego_width_m: float = _f(2.0, 0.0, 5.0, open_lo=True)
    ego_x0_m: float = _f(-25.0)
    ego_y0_m: float = _f(0.0)
    ego_vx0_mps: float = _f(10.0, 0.0, 50.0)
    ego_vy0_mps: float = _f(0.0, -10.0, 10.0)
    ego_accel_lon_min_mps2: float = _f(-6.0, -20.0, 0.0, doc="strongest braking")
    ego_accel_lon_max_mps2: float = _f(3.0, 0.0, 20.0, doc="strongest throttle")
    ego_accel_lat_max_mps2: float = _f(3.0, 0.0, 20.0, doc="lateral acceleration limit, both sides")
    ego_speed_max_mps: float = _f(25.0, 0.0, 80.0, open_lo=True)
    ego_lat_speed_max_mps: float = _f(3.0, 0.0, 20.0, doc="|vy| limit")
    ego_heading_max_rad: float = _f(0.35, 0.0, 1.5, doc="with ego_point_mass off, |vy| <= vx tan(heading_max): "
                                                       "a car cannot slide sideways")
    ego_point_mass: bool = _f(True, static=True, doc="the paper's ego: |vy| <= ego_lat_speed_max at any speed, even at rest "
                                         "(no heading limit); False: ego_heading_max_rad applies")
    eye_offset_x_m: float = _f(0.0, -10.0, 10.0, doc="driver's eye relative to the ego centre, along x")
    eye_offset_y_m: float = _f(0.0, -3.0, 3.0, doc="driver's eye relative to the ego centre, along y")
    # road (ours): ego lane centred on y = 0, oncoming lane above, kerb below
    road_right_edge_y_m: float = _f(-1.75, doc="kerb on the truck's side; lateral intrusion is measured from here")
    road_left_edge_y_m: float = _f(5.25, doc="far edge of the oncoming lane")
    lane_width_m: float = _f(3.5, 0.0, 10.0, open_lo=True)
    goal_x_m: float = _f(40.0, doc="episode succeeds when the ego centre passes this x")
    # occluder (appendix B)
    occ_cx_m: float = _f(5.0)
    occ_cy_m: float = _f(-4.0)
    occ_length_m: float = _f(10.0, 0.0, 100.0, open_lo=True)
    occ_width_m: float = _f(4.0, 0.0, 100.0, open_lo=True)
    # collision and TTC
    collision_dist_m: float = _f(1.0, 0.0, 10.0, open_lo=True, doc="ego footprint to pedestrian point")
    ttc_cap_s: float = _f(10.0, 0.0, 100.0, open_lo=True)
    # observation: sensor faults, all off by default; they change only the observation (world.sensor)
    meas_noise_std_m: float = _f(0.0, 0.0, 10.0, doc="Gaussian noise on the measured pedestrian position")
    detect_miss_prob: float = _f(0.0, 0.0, 1.0, doc="chance per step that a visible pedestrian is reported hidden")
    obs_latency_steps: int = field(default=0, metadata={"range": (0, MAX_OBS_LATENCY_STEPS),
                                                        "doc": "the detection reported is this many steps old"})
    phantom_rate_per_step: float = _f(0.0, 0.0, 1.0,
                                      doc="chance per step without a detection of a false one in the truck's shadow")
    phantom_reach_m: float = _f(10.0, 0.0, 100.0, doc="phantoms lie in the truck's lateral band within this of its ends")
    # pedestrian, common (appendix B)
    ped_start_x_mean_m: float = _f(12.0)
    ped_start_y_mean_m: float = _f(-4.0)
    ped_start_std_m: float = _f(2.0 / 3.0, 0.0, 10.0)
    ped_start_margin_m: float = _f(0.1, 0.0, 2.0, doc="clip margin keeping the start strictly hidden")
    ped_v_max_lo_mps: float = _f(4.0, 0.0, 20.0)
    ped_v_max_hi_mps: float = _f(8.0, 0.0, 20.0)
    ped_a_max_lo_mps2: float = _f(4.0, 0.0, 30.0, open_lo=True)
    ped_a_max_hi_mps2: float = _f(8.0, 0.0, 30.0, open_lo=True)
    ped_walk_speed_lo_mps: float = _f(1.5, 0.0, 10.0, doc="target speed of hesitant / turning-back / sudden-stop (ours)")
    ped_walk_speed_hi_mps: float = _f(3.0, 0.0, 10.0)
    # hesitant
    hes_d_act_lo_m: float = _f(15.0, 0.0, 100.0)
    hes_d_act_hi_m: float = _f(25.0, 0.0, 100.0)
    hes_t_hesitate_lo_s: float = _f(0.0, 0.0, 10.0)
    hes_t_hesitate_hi_s: float = _f(1.0, 0.0, 10.0)
    hes_t_move_lo_s: float = _f(1.5, 0.0, 10.0, open_lo=True)
    hes_t_move_hi_s: float = _f(2.5, 0.0, 10.0)
    hes_p_reverse: float = _f(0.5, 0.0, 1.0, doc="chance a hesitation is a slight reverse, not a stop (ours)")
    hes_reverse_speed_mps: float = _f(0.5, 0.0, 5.0, doc="speed of a slight reverse (ours)")
    # deceptive accelerating
    dec_d_act_lo_m: float = _f(15.0, 0.0, 100.0)
    dec_d_act_hi_m: float = _f(25.0, 0.0, 100.0)
    dec_v_slow_lo_mps: float = _f(1.5, 0.0, 10.0)
    dec_v_slow_hi_mps: float = _f(4.0, 0.0, 10.0)
    dec_d_trig_lo_m: float = _f(4.0, -50.0, 100.0)
    dec_d_trig_hi_m: float = _f(8.0, -50.0, 100.0)
    # turning back
    tb_d_act_lo_m: float = _f(15.0, 0.0, 100.0)
    tb_d_act_hi_m: float = _f(25.0, 0.0, 100.0)
    tb_d_trig_lo_m: float = _f(4.0, -50.0, 100.0)
    tb_d_trig_hi_m: float = _f(8.0, -50.0, 100.0)
    tb_turn_lo_m: float = _f(2.0, 0.0, 20.0, doc="lateral intrusion past the kerb before turning back")
    tb_turn_hi_m: float = _f(6.0, 0.0, 20.0)
    # sudden stop
    ss_d_act_lo_m: float = _f(15.0, 0.0, 100.0)
    ss_d_act_hi_m: float = _f(20.0, 0.0, 100.0)
    ss_stop_lo_m: float = _f(0.0, 0.0, 20.0, doc="lateral stop position past the kerb")
    ss_stop_hi_m: float = _f(4.0, 0.0, 20.0)
    # sudden appearance
    sa_d_act_lo_m: float = _f(10.0, 0.0, 100.0)
    sa_d_act_hi_m: float = _f(15.0, 0.0, 100.0)
    sa_initial_speed_frac: float = _f(0.5, 0.0, 1.0, doc="speed at activation as a share of v_max (ours)")

    def __post_init__(self):
        # Validate only when built from concrete Python numbers (not when JAX rebuilds it from tracers).
        if config.is_concrete(self):
            validate(self)

    def replace(self, **changes) -> "EnvParams":
        if "mode" in changes:
            changes["mode"] = mode_id(changes["mode"])
        return config.replace(self, **changes)

    @property
    def mode_name(self) -> str:
        return MODE_NAMES[int(self.mode)]

    def to_dict(self) -> dict:
        return config.to_dict(self)


config.register(EnvParams)

_PAIRS = [(n[: -len("_lo" + s)], s) for n in EnvParams.__dataclass_fields__ for s in ("_m", "_s", "_mps", "_mps2") if n.endswith("_lo" + s)]


def validate(p: EnvParams) -> None:
    """Raise ValueError naming the first parameter outside its allowed range."""
    config.check_ranges(p)
    for base, suffix in _PAIRS:
        lo_v, hi_v = getattr(p, f"{base}_lo{suffix}"), getattr(p, f"{base}_hi{suffix}")
        if lo_v > hi_v:
            raise ValueError(f"{base}_lo{suffix} ({lo_v}) must not exceed {base}_hi{suffix} ({hi_v})")
    if p.road_left_edge_y_m - p.road_right_edge_y_m < p.ego_width_m:
        raise ValueError("road_left_edge_y_m - road_right_edge_y_m must be at least ego_width_m")
    if p.goal_x_m <= p.ego_x0_m:
        raise ValueError(f"goal_x_m must be greater than ego_x0_m ({p.ego_x0_m}); got {p.goal_x_m}")


def make_params(mode: str | int = "random", **overrides) -> EnvParams:
    """``EnvParams`` with the paper's defaults, a mode by name, and any field overridden by name."""
    return EnvParams().replace(mode=mode_id(mode), **overrides)


# What a driver sees of the world when an episode starts: the road, the truck and its own car. An agent's model
# takes these from the episode's world (``agents.base.with_world``), so one compiled agent serves every world of
# a batch; the pedestrian's behaviour and the sensor's faults stay the world's secret.
GEOMETRY_FIELDS = (
    "dt_s", "ego_length_m", "ego_width_m", "ego_accel_lon_min_mps2", "ego_accel_lon_max_mps2",
    "ego_accel_lat_max_mps2", "ego_speed_max_mps", "ego_lat_speed_max_mps", "ego_heading_max_rad", "ego_point_mass",
    "eye_offset_x_m", "eye_offset_y_m", "road_right_edge_y_m", "road_left_edge_y_m", "lane_width_m", "goal_x_m",
    "occ_cx_m", "occ_cy_m", "occ_length_m", "occ_width_m", "collision_dist_m",
)  # fmt: skip

