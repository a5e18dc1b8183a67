"""Classical 2D and 3D visual-servo controllers (SPEC 6), batched over environments.

They read the same 12D observation as the policies, o = [v_b, omega_b, g_b, u, v, d] (no target world
position), and produce the same normalised 4D action [a_T, a_tx, a_ty, a_tz]:

    e_d   = d - d*/range                                     (both normalised)
    a_tz  = s_u (Kp_u u + Kd_u du) - Kd_wz w_z
    a_T   = a_hover + s_v (Kp_v v + Kd_v dv) - Kd_vz v_z,     a_hover = 2/rho - 1
    a_tx  = s_r Kp_r g_y - Kd_r w_x
    a_ty  = s_p Kp_p g_x - Kd_p w_y + a_vis_p
    2D: a_vis_p = 0        3D: a_vis_p = s_d (Kp_d e_d + Kd_d de_d)

du, dv, de_d are finite differences of consecutive policy steps divided by the policy dt. A cue of
all zeros is "not visible" (the environment zeroes it then): only the inner stabilisation terms act,
and the derivative memory restarts. Every command is clipped to fixed limits.

With a `SearchConfig` (issue 27), a controller that has lost the target searches for it: after a grace time it
yaws towards where the target was last seen (the sign of its last u; right when it left at the centre), sweeping
back and forth with a growing reach, at a commanded yaw rate held by the rate loop:

    a_tz = Kd_wz (w_search - w_z),   w_search = s_u sign(u_last) rate (reversed at each sweep bound)
"""

from __future__ import annotations

from dataclasses import dataclass

import torch


@dataclass(frozen=True)
class ServoGains:
    """Gains and signs; s_* follow the camera/body conventions (u right, v down, body z up)."""

    kp_u: float = 0.05
    kd_u: float = 0.005
    kd_wz: float = 0.03
    kp_v: float = 1.0
    kd_v: float = 0.05
    kd_vz: float = 0.3
    kp_r: float = 0.5
    kd_r: float = 0.06
    kp_p: float = 0.5
    kd_p: float = 0.06
    kp_d: float = 0.25
    kd_d: float = 0.3
    s_u: float = -1.0
    """u > 0 (target right of centre, body -y) needs a negative yaw moment."""
    s_v: float = -1.0
    """v > 0 (target below centre) needs less thrust."""
    s_r: float = 1.0
    """g_y = -sin(roll): a positive roll is corrected by a negative roll moment."""
    s_p: float = -1.0
    """g_x = sin(pitch): a positive (nose-down) pitch is corrected by a negative pitch moment."""
    s_d: float = 1.0
    """e_d > 0 (too far) pitches nose down, flying forward."""
    thrust_limit: float = 1.0
    """|a_T| clip."""
    moment_limit: float = 1.0
    """|a_tau| clip."""


@dataclass(frozen=True)
class SearchConfig:
    """How a classical controller searches for a lost target."""

    rate_rad_s: float = 2.0
    """Commanded yaw rate while searching [rad/s]."""
    grace_s: float = 0.3
    """Time without the target before the search starts [s] (a short occlusion passes without one)."""
    sweep_rad: float = 1.4
    """The first sweep's reach [rad] (80 deg: a target that jumped 50-80 deg off the axis comes into view); each
    later sweep turns back through twice this."""


CONTROLLERS: tuple[str, ...] = ("classical2d", "classical3d")
"""The classical controllers by name: Classical Servo 2D (no depth term) and 3D (SPEC 6)."""

GAIN_NAMES = ("kp_u", "kd_u", "kd_wz", "kp_v", "kd_v", "kd_vz", "kp_r", "kd_r", "kp_p", "kd_p", "kp_d", "kd_d")
"""The tunable gains (signs and limits stay fixed)."""
DEPTH_GAINS = ("kp_d", "kd_d")
"""The depth loop's gains: Classical 3D uses them, 2D has no depth term."""


def gains_used(kind: str) -> tuple[str, ...]:
    """The gains of GAIN_NAMES that `kind`'s law uses (2D: ten, 3D: twelve): the ones a tuner moves."""
    if kind not in CONTROLLERS:
        raise ValueError(f"unknown controller {kind!r} (known: {', '.join(CONTROLLERS)})")
    return GAIN_NAMES if kind == CONTROLLERS[1] else tuple(n for n in GAIN_NAMES if n not in DEPTH_GAINS)


class ClassicalServo:
    """Classical Servo 2D (`depth=False`) or 3D (`depth=True`) for `num_envs` environments."""

    def __init__(self, gains: ServoGains, depth: bool, num_envs: int, thrust_to_weight: float,
                 desired_depth_norm: float, policy_dt_s: float, device: str = "cpu", gain_matrix=None,
                 search: SearchConfig | None = None):
        """`gain_matrix` (num_envs, len(GAIN_NAMES)) gives each environment its own gains (for a
        population search); otherwise every environment uses `gains`. `search`: search for a lost target."""
        self.search = search
        self.gains = gains
        self.depth = depth
        self.a_hover = 2.0 / thrust_to_weight - 1.0
        self.desired_depth_norm = desired_depth_norm
        self.dt = policy_dt_s
        if gain_matrix is None:
            self.k = {name: float(getattr(gains, name)) for name in GAIN_NAMES}
        else:
            gm = torch.as_tensor(gain_matrix, dtype=torch.float32, device=device)
            self.k = {name: gm[:, i] for i, name in enumerate(GAIN_NAMES)}
        self.prev_cue = torch.zeros(num_envs, 3, device=device)  # (N, 3) u, v, e_d at the last step
        self.has_prev = torch.zeros(num_envs, dtype=torch.bool, device=device)  # (N,)
        self.last_dir = torch.zeros(num_envs, device=device)  # (N,) +1 / -1: the side the target was last seen on
        self.lost_s = torch.zeros(num_envs, device=device)  # (N,) time without the target [s]

    @property
    def name(self) -> str:
        return (CONTROLLERS[1] if self.depth else CONTROLLERS[0]) + ("+search" if self.search else "")

    def reset(self, done: torch.Tensor | None = None) -> None:
        """Forget the derivative and search memory of the environments that reset (all when `done` is None)."""
        if done is None:
            self.has_prev.zero_()
            self.last_dir.zero_()
            self.lost_s.zero_()
        else:
            keep = done < 0.5
            self.has_prev &= keep
            self.last_dir *= keep
            self.lost_s *= keep

    def _search_rate(self, u: torch.Tensor, visible: torch.Tensor) -> torch.Tensor:
        """(N,) the commanded yaw rate of a search [rad/s]: 0 while the target is visible, before it was first seen,
        and during the grace time."""
        sc = self.search
        self.last_dir.copy_(torch.where(visible, torch.where(u < 0.0, -1.0, 1.0), self.last_dir))
        self.lost_s.copy_(torch.where(visible, torch.zeros_like(self.lost_s), self.lost_s + self.dt))
        tau = self.lost_s - sc.grace_s
        leg = sc.sweep_rad / sc.rate_rad_s  # the first sweep's duration [s]
        back = torch.floor((tau - leg).clamp(min=0.0) / (2.0 * leg)) % 2 == 0  # on a reversed sweep
        direction = torch.where((tau > leg) & back, -self.last_dir, self.last_dir)
        return torch.where(tau > 0.0, self.gains.s_u * direction * sc.rate_rad_s, torch.zeros_like(tau))

    def __call__(self, obs_full: torch.Tensor) -> torch.Tensor:
        """(N, 12) observation -> (N, 4) action."""
        g, k = self.gains, self.k
        v_b, w_b, g_b = obs_full[:, 0:3], obs_full[:, 3:6], obs_full[:, 6:9]
        u, v, d = obs_full[:, 9], obs_full[:, 10], obs_full[:, 11]
        visible = (obs_full[:, 9:12] != 0.0).any(dim=1)
        e_d = d - self.desired_depth_norm
        cue = torch.stack([u, v, e_d], dim=1)
        ok = (self.has_prev & visible).unsqueeze(1)
        rate = torch.where(ok, (cue - self.prev_cue) / self.dt, torch.zeros_like(cue))  # finite differences
        self.prev_cue.copy_(cue)
        self.has_prev.copy_(visible)
        vis = visible.float()
        du, dv, de = rate[:, 0], rate[:, 1], rate[:, 2]
        a_tz = vis * g.s_u * (k["kp_u"] * u + k["kd_u"] * du) - k["kd_wz"] * w_b[:, 2]
        if self.search is not None:
            a_tz = a_tz + k["kd_wz"] * self._search_rate(u, visible)
        a_t = self.a_hover + vis * g.s_v * (k["kp_v"] * v + k["kd_v"] * dv) - k["kd_vz"] * v_b[:, 2]
        a_tx = g.s_r * k["kp_r"] * g_b[:, 1] - k["kd_r"] * w_b[:, 0]
        a_ty = g.s_p * k["kp_p"] * g_b[:, 0] - k["kd_p"] * w_b[:, 1]
        if self.depth:
            a_ty = a_ty + vis * g.s_d * (k["kp_d"] * e_d + k["kd_d"] * de)
        return torch.stack([
            a_t.clamp(-g.thrust_limit, g.thrust_limit),
            a_tx.clamp(-g.moment_limit, g.moment_limit),
            a_ty.clamp(-g.moment_limit, g.moment_limit),
            a_tz.clamp(-g.moment_limit, g.moment_limit),
        ], dim=1)
