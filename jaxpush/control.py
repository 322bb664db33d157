"""Tracking controllers: references → ideal velocities → QP → u (paper §IV-B).

Notation (DESIGN.md §1): x_a robot, x_u object, x_r = x_u − x_a (µm); s = ‖x_r‖/(r_a+r_u);
u ∈ R² the rolling command (rad/s); ĝ_k the learned input matrices (µm/rad).

Every controller is an ``eqx.Module`` holding its parameters (model weights, gains) as
arrays, so a sweep over gains is a ``vmap``. All share one step signature

    step(params, state, obs, ref) -> (u, state, info)

used unchanged by the simulator rollout (``params`` is then the rollout's policy) and by
the hardware adapter. ``params.init()`` returns the initial state.

Controllers:
  :class:`AdaptiveQP`          the paper's adaptive optimal controller (eq. optimal with
                               the online update law); ``adapt = 0`` freezes the weights.
  :class:`PController`         the model-free proportional baseline of Fig. "traj".
  :class:`FeedbackLinearization`  u = ĝ_u⁻¹ ẋ_u^ide with the learned model, no constraints.

Distance constraint sign. The paper's eq. (optimal) writes x_rᵀĝ_r u ≤ 0 for s ≤ s_min,
while its text says the constraint must *expand* the distance. With x_r = x_u − x_a,
d‖x_r‖²/dt = 2x_rᵀẋ_r, so expansion is x_rᵀĝ_r u ≥ 0; we implement the text (≥ 0 when
too close, ≤ 0 when too far). The literal sign would drive the robot into the object.

Invalid observations (a lost detection) give u = 0 and skip adaptation: the hardware loop
degrades to zero field instead of raising.
"""

import dataclasses
from typing import Literal, NamedTuple

import equinox as eqx
import jax.numpy as jnp

from jaxpush import adapt, geometry
from jaxpush._types import Array, Bool, Float, Int, Observation, Reference, Scalar, Vec2
from jaxpush.config import ConfigError
from jaxpush.qp import controller_qp, solve_disk_halfplane

__all__ = [
    "AdaptiveQP",
    "ControlConfig",
    "ControlInfo",
    "ControlState",
    "FeedbackLinearization",
    "PController",
    "ideal_velocities",
    "make_controller",
    "step",
]


@dataclasses.dataclass(frozen=True)
class ControlConfig:
    """[control] section. Defaults are the paper's hyper-parameters (§V-B)."""

    kind: Literal["adaptive_qp", "p", "feedback_linearization"] = "adaptive_qp"
    alpha: float = 1.0  # 1/s, gain of the ideal velocities (paper eqs. ideal_u, ideal_r)
    lam: float = 2.0  # weight of the relative task in the QP, and λ_r of the update law
    u_max: float = 6.283185307179586  # rad/s, bound on ‖u‖ (paper: 2π)
    s_min: float = 2.25  # minimum safe normalized distance
    s_max: float = 4.0  # maximum operating normalized distance
    tau1: float = 0.1  # update-law gain on the task error
    tau2: float = 0.1  # update-law gain on the prediction error
    adapt: bool = True  # online update on/off
    w_bound: float = 1.0e6  # µm/rad, elementwise bound on adapted weights
    adapt_normalized: bool = True  # divide the update by 1 + ‖φ‖²‖Ru‖² (jaxpush.adapt)
    adapt_antiwindup: bool = True  # drop the τ1 (task-error) term while ‖u‖ = u_max
    x_r_avg_um: float = 0.0  # desired standoff ‖x_r^des‖; 0 = estimate from the training data
    p_gain: float = 0.5  # (rad/s)/µm, proportional baseline gain
    p_standoff_um: float = 0.0  # pushing-point distance of the P baseline; 0 = x_r_avg

    def __post_init__(self):
        for name in ("alpha", "lam", "u_max", "p_gain", "w_bound"):
            if not getattr(self, name) > 0:
                raise ConfigError(f"control.{name}: expected > 0, got {getattr(self, name)!r}")
        for name in ("tau1", "tau2", "x_r_avg_um", "p_standoff_um"):
            if getattr(self, name) < 0:
                raise ConfigError(f"control.{name}: expected >= 0, got {getattr(self, name)!r}")
        if not 1.0 <= self.s_min < self.s_max:
            raise ConfigError(
                f"control.s_min, control.s_max: expected 1 <= s_min < s_max, got "
                f"{self.s_min!r}, {self.s_max!r}"
            )


class ControlState(NamedTuple):
    """Controller memory between frames.

    ``W_u``, ``W_r`` are the adapted weights (empty (2, 0) for model-free controllers);
    ``prev_*`` hold the previous valid frame, its command and task errors, from which the
    prediction error of the next frame is measured.
    """

    W_u: Float[Array, "2 p"]
    W_r: Float[Array, "2 p"]
    prev_t: Scalar
    prev_x_u: Vec2
    prev_x_r: Vec2
    prev_u: Vec2
    prev_dx_u: Vec2
    prev_dx_r: Vec2
    prev_saturated: Bool[Array, ""]
    has_prev: Bool[Array, ""]


class ControlInfo(NamedTuple):
    """Per-step diagnostics (all finite).

    Attributes:
      s: normalized distance of this frame.
      active: QP active set (0 none, 1 half-plane, 2 disk, 3 both); −1 for non-QP.
      constraint: −1 when the s ≤ s_min half-plane was imposed, +1 for s ≥ s_max, 0 none.
      feasible: QP feasibility flag.
      xdot_u_pred, xdot_r_pred: ĝ_k u for the command returned, µm/s.
      e_u, e_r: prediction errors of the previous command measured on this frame, µm/s
        (0 when no previous valid frame).
      dx_u: target task error Δx_u, µm.
      valid: the observation was valid (u = 0 otherwise).
      adapted: the weights were updated on this step.
    """

    s: Scalar
    active: Int[Array, ""]
    constraint: Int[Array, ""]
    feasible: Bool[Array, ""]
    xdot_u_pred: Vec2
    xdot_r_pred: Vec2
    e_u: Vec2
    e_r: Vec2
    dx_u: Vec2
    valid: Bool[Array, ""]
    adapted: Bool[Array, ""]


def _zero_state(p: int, dtype) -> ControlState:
    z2 = jnp.zeros(2, dtype)
    return ControlState(
        W_u=jnp.zeros((2, p), dtype),
        W_r=jnp.zeros((2, p), dtype),
        prev_t=jnp.zeros((), dtype),
        prev_x_u=z2,
        prev_x_r=z2,
        prev_u=z2,
        prev_dx_u=z2,
        prev_dx_r=z2,
        prev_saturated=jnp.array(False),
        has_prev=jnp.array(False),
    )


def _sat(u: Vec2, u_max) -> Vec2:
    """Scale u onto the disk ‖u‖ ≤ u_max (direction kept)."""
    n = geometry.safe_norm(u)
    return u * jnp.minimum(1.0, u_max / jnp.maximum(n, 1e-30))


def ideal_velocities(x_u: Vec2, x_r: Vec2, x_des: Vec2, x_r_avg, alpha):
    """Task errors and ideal velocities (paper eqs. delta, desire, ideal_u, ideal_r).

    x_r^des = −x_r^avg (x_u − x_des)/‖x_u − x_des‖; when the object sits on its target the
    direction is taken from the current x_r (the robot holds its bearing), and when also
    x_r = 0 from +x̂: never NaN.

    Returns:
      (dx_u, dx_r, xdot_u_ide, xdot_r_ide), µm and µm/s.
    """
    dx_u = x_u - x_des
    push_dir = geometry.unit(-dx_u, fallback=geometry.unit(x_r))
    x_r_des = x_r_avg * push_dir
    dx_r = x_r - x_r_des
    return dx_u, dx_r, -alpha * dx_u, -alpha * dx_r


def _measure(state: ControlState, obs: Observation, x_r: Vec2, model):
    """Prediction errors of the previous command, measured between frames."""
    dt = obs.t - state.prev_t
    ok = state.has_prev & obs.valid & (dt > 0)
    dts = jnp.where(ok, dt, 1.0)
    v_u = (obs.x_u - state.prev_x_u) / dts
    v_r = (x_r - state.prev_x_r) / dts
    pred_u, pred_r = model(state.prev_x_r, state.prev_u)
    e_u = jnp.where(ok, v_u - pred_u, 0.0)
    e_r = jnp.where(ok, v_r - pred_r, 0.0)
    return ok, dts, e_u, e_r


def _next_state(state, obs, x_r, u, dx_u, dx_r, W_u, W_r, saturated=False) -> ControlState:
    keep = obs.valid

    def pick(new, old):
        return jnp.where(keep, new, old)

    return ControlState(
        W_u=W_u,
        W_r=W_r,
        prev_t=pick(obs.t, state.prev_t),
        prev_x_u=pick(obs.x_u, state.prev_x_u),
        prev_x_r=pick(x_r, state.prev_x_r),
        prev_u=pick(u, state.prev_u),
        prev_dx_u=pick(dx_u, state.prev_dx_u),
        prev_dx_r=pick(dx_r, state.prev_dx_r),
        prev_saturated=pick(jnp.asarray(saturated), state.prev_saturated),
        # a lost frame breaks the velocity measurement chain
        has_prev=keep,
    )


class AdaptiveQP(eqx.Module):
    """The paper's adaptive optimal tracking controller.

    Each step: measure the prediction error of the last command and update Ŵ (paper eq.
    online update); compute task errors and ideal velocities; solve the QP (paper eq.
    optimal) exactly with :func:`jaxpush.qp.solve_disk_halfplane`.

    Attributes:
      model: fitted :class:`jaxpush.model.DecoupledModel` (centres/widths frozen).
      alpha, lam, u_max, s_min, s_max, tau1, tau2: paper hyper-parameters.
      x_r_avg: desired standoff ‖x_r^des‖, µm.
      adapt: 1.0 to adapt online, 0.0 to freeze the weights.
      w_bound: elementwise bound on the adapted weights.
      normalize: 1.0 for the normalized update law, 0.0 for the paper's literal one.
      antiwindup: 1.0 to drop the task-error (τ1) term of the update over periods whose
        command was saturated (‖u‖ = u_max). The τ1 term integrates the tracking error;
        while u is saturated the QP cannot act on the resulting change of ĝ, so the
        weights wind up: on the full plant with the paper's τ1 = 0.1 the normal gain of
        N_u is driven through zero and the object stops (experiments/icra.py,
        ``--set control.adapt_antiwindup=false``). Conditional integration is the
        standard anti-windup remedy.
    """

    model: eqx.Module
    alpha: Scalar
    lam: Scalar
    u_max: Scalar
    s_min: Scalar
    s_max: Scalar
    tau1: Scalar
    tau2: Scalar
    x_r_avg: Scalar
    adapt: Scalar
    w_bound: Scalar
    normalize: Scalar
    antiwindup: Scalar

    def init(self) -> ControlState:
        st = _zero_state(self.model.W_u.shape[1], self.model.W_u.dtype)
        return st._replace(W_u=self.model.W_u, W_r=self.model.W_r)

    def qp_problem(self, state: ControlState, obs: Observation, ref: Reference):
        """The step up to its QP: ``((H, c, a, b), mid)``.

        Measures the prediction error of the last command, updates Ŵ (paper eq. online
        update), computes task errors and ideal velocities and the QP data (paper eq.
        optimal). ``mid`` carries what :meth:`finish` needs; splitting here lets the
        hardware adapter solve the QP outside JAX (proxsuite backend).
        """
        model = adapt.apply(self.model, adapt.AdaptState(state.W_u, state.W_r))
        x_r = obs.x_u - obs.x_a
        ok, dts, e_u, e_r = _measure(state, obs, x_r, model)
        # paper eq. (online update), with the regressor of the period just measured
        tau1 = jnp.where((self.antiwindup > 0) & state.prev_saturated, 0.0, self.tau1)
        new = adapt.update(
            adapt.AdaptState(state.W_u, state.W_r),
            model,
            state.prev_x_r,
            state.prev_u,
            state.prev_dx_u,
            state.prev_dx_r,
            e_u,
            e_r,
            dts,
            tau1,
            self.tau2,
            self.lam,
            self.w_bound,
            self.normalize > 0,
        )
        do_adapt = ok & (self.adapt > 0)
        W_u = jnp.where(do_adapt, new.W_u, state.W_u)
        W_r = jnp.where(do_adapt, new.W_r, state.W_r)
        model = adapt.apply(model, adapt.AdaptState(W_u, W_r))

        dx_u, dx_r, vu_ide, vr_ide = ideal_velocities(
            obs.x_u, x_r, ref.x_des, self.x_r_avg, self.alpha
        )
        g_u, g_r = model.gains(x_r)
        s = geometry.normalized_distance(x_r, model.r_a, model.r_u)
        # paper eq. (optimal) in standard form ½uᵀHu + cᵀu, disk ∩ half-plane
        qp = controller_qp(g_u, g_r, vu_ide, vr_ide, self.lam, x_r, s, self.s_min, self.s_max)
        mid = (W_u, W_r, x_r, dx_u, dx_r, g_u, g_r, s, e_u, e_r, do_adapt)
        return qp, mid

    def finish(self, state: ControlState, obs: Observation, mid, u: Vec2, active, feasible):
        """The step after its QP: ``(u, state, info)`` for the QP solution u."""
        W_u, W_r, x_r, dx_u, dx_r, g_u, g_r, s, e_u, e_r, do_adapt = mid
        u = jnp.where(obs.valid, u, 0.0)
        too_close = s <= self.s_min
        too_far = s >= self.s_max
        info = ControlInfo(
            s=s,
            active=jnp.asarray(active, jnp.int32),
            constraint=jnp.where(too_close, -1, jnp.where(too_far, 1, 0)).astype(jnp.int32),
            feasible=jnp.asarray(feasible),
            xdot_u_pred=g_u @ u,
            xdot_r_pred=g_r @ u,
            e_u=e_u,
            e_r=e_r,
            dx_u=dx_u,
            valid=jnp.asarray(obs.valid),
            adapted=do_adapt,
        )
        saturated = info.active >= 2
        return u, _next_state(state, obs, x_r, u, dx_u, dx_r, W_u, W_r, saturated), info

    def __call__(self, state: ControlState, obs: Observation, ref: Reference):
        (H, c, a, b), mid = self.qp_problem(state, obs, ref)
        u, qinfo = solve_disk_halfplane(H, c, self.u_max, a, b)
        return self.finish(state, obs, mid, u, qinfo.active, qinfo.feasible)


def _model_free_info(obs, x_r, s, u, dx_u) -> ControlInfo:
    z = jnp.zeros(2, x_r.dtype)
    return ControlInfo(
        s=s,
        active=jnp.array(-1, jnp.int32),
        constraint=jnp.array(0, jnp.int32),
        feasible=jnp.array(True),
        xdot_u_pred=z,
        xdot_r_pred=z,
        e_u=z,
        e_r=z,
        dx_u=dx_u,
        valid=jnp.asarray(obs.valid),
        adapted=jnp.array(False),
    )


class PController(eqx.Module):
    """Model-free proportional baseline (paper Fig. "traj").

    The robot is driven towards the pushing point x_p = x_u + d·(x_u − x_des)/‖x_u − x_des‖,
    a distance d behind the object on the line from its target:
    u = sat(k_p (x_p − x_a), u_max), the rolling direction being the direction to x_p.
    It needs no model, but nothing keeps the robot off the object: when the object passes
    its target, x_p jumps to the far side and the robot rolls straight at it.

    Attributes:
      gain: k_p, (rad/s)/µm.  u_max: rad/s.  standoff: d, µm.  r_a, r_u: radii, µm.
    """

    gain: Scalar
    u_max: Scalar
    standoff: Scalar
    r_a: Scalar
    r_u: Scalar

    def init(self) -> ControlState:
        return _zero_state(0, jnp.asarray(self.gain).dtype)

    def __call__(self, state: ControlState, obs: Observation, ref: Reference):
        x_r = obs.x_u - obs.x_a
        dx_u = obs.x_u - ref.x_des
        behind = geometry.unit(dx_u, fallback=-geometry.unit(x_r))
        x_p = obs.x_u + self.standoff * behind
        u = _sat(self.gain * (x_p - obs.x_a), self.u_max)
        u = jnp.where(obs.valid, u, 0.0)
        s = geometry.normalized_distance(x_r, self.r_a, self.r_u)
        info = _model_free_info(obs, x_r, s, u, dx_u)
        return u, _next_state(state, obs, x_r, u, dx_u, x_r, state.W_u, state.W_r), info


class FeedbackLinearization(eqx.Module):
    """u = ĝ_u(x_r)⁺ ẋ_u^ide with the learned model, saturated to ‖u‖ ≤ u_max.

    The pseudo-inverse is Tikhonov-regularized, (ĝᵀĝ + εI)⁻¹ĝᵀ with ε = ``reg`` (µm/rad)²,
    in closed form, so a singular model gives a finite (small) command. No distance
    constraint and no adaptation: the "straightforward approach" of paper §IV-B.
    """

    model: eqx.Module
    alpha: Scalar
    u_max: Scalar
    reg: Scalar

    def init(self) -> ControlState:
        return _zero_state(0, self.model.W_u.dtype)

    def __call__(self, state: ControlState, obs: Observation, ref: Reference):
        x_r = obs.x_u - obs.x_a
        dx_u = obs.x_u - ref.x_des
        v = -self.alpha * dx_u
        g = self.model.g_u(x_r)
        A = g.T @ g + self.reg * jnp.eye(2, dtype=g.dtype)
        det = A[0, 0] * A[1, 1] - A[0, 1] * A[1, 0]
        inv = jnp.array([[A[1, 1], -A[0, 1]], [-A[1, 0], A[0, 0]]]) / det
        u = _sat(inv @ (g.T @ v), self.u_max)
        u = jnp.where(obs.valid, u, 0.0)
        s = geometry.normalized_distance(x_r, self.model.r_a, self.model.r_u)
        info = _model_free_info(obs, x_r, s, u, dx_u)
        info = info._replace(xdot_u_pred=g @ u, xdot_r_pred=self.model.g_r(x_r) @ u)
        return u, _next_state(state, obs, x_r, u, dx_u, x_r, state.W_u, state.W_r), info


def step(params, state: ControlState, obs: Observation, ref: Reference):
    """The single controller step (DESIGN.md §4 rule 5): ``(u, state, info)``."""
    return params(state, obs, ref)


def make_controller(
    cfg: ControlConfig, model=None, x_r_avg_um: float | None = None, dtype=jnp.float32
):
    """Build the controller a config names.

    Args:
      cfg: the [control] section.
      model: fitted decoupled model (required except for ``kind = "p"``).
      x_r_avg_um: the standoff estimated from the training data (paper eq. desire); used
        when ``cfg.x_r_avg_um`` is 0.
    """
    x_r_avg = cfg.x_r_avg_um or x_r_avg_um
    if not x_r_avg:
        raise ConfigError("control.x_r_avg_um: is 0 and no estimate from data was given")

    def f(v):
        return jnp.asarray(v, dtype)

    if cfg.kind == "p":
        if model is None:
            raise ConfigError("control.kind = 'p' needs the body radii; pass the model")
        return PController(
            gain=f(cfg.p_gain),
            u_max=f(cfg.u_max),
            standoff=f(cfg.p_standoff_um or x_r_avg),
            r_a=f(model.r_a),
            r_u=f(model.r_u),
        )
    if model is None:
        raise ConfigError(f"control.kind = {cfg.kind!r} needs a fitted model")
    if cfg.kind == "feedback_linearization":
        return FeedbackLinearization(
            model=model, alpha=f(cfg.alpha), u_max=f(cfg.u_max), reg=f(1e-6)
        )
    return AdaptiveQP(
        model=model,
        alpha=f(cfg.alpha),
        lam=f(cfg.lam),
        u_max=f(cfg.u_max),
        s_min=f(cfg.s_min),
        s_max=f(cfg.s_max),
        tau1=f(cfg.tau1),
        tau2=f(cfg.tau2),
        x_r_avg=f(x_r_avg),
        adapt=f(1.0 if cfg.adapt else 0.0),
        w_bound=f(cfg.w_bound),
        normalize=f(1.0 if cfg.adapt_normalized else 0.0),
        antiwindup=f(1.0 if cfg.adapt_antiwindup else 0.0),
    )
