"""The rig's mechanism in pymunk: parallelogram arm, two-axis force joystick, rigid barrier.

Geometry (docs/conventions.md; absolute angles q1, q2 from the base x axis, u_i = (cos q_i, sin q_i)):
shoulder at the origin, elbow at l1 u1, link 2's end at l1 u1 + l2 u2. The crank on motor 2
turns about the origin and points away from link 2 (its tip at -a u2); link 2 has a rear
extension to l1 u1 - a u2; the coupler bar (length l1) joins the two: a parallelogram, so
motor 2 sets the absolute angle q2. Bodies are joined by pivots; no gravity (horizontal).

Actuation: motor 1 is a body torque on link 1, motor 2 on the crank; the reactions go to the
static base. Joint friction (viscous + Coulomb) acts at the three joints that turn in
bearings with relative motion: motor 1 (link 1 / base), motor 2 (crank / base) and the elbow
(link 2 / link 1). Coulomb friction is a pymunk SimpleMotor of rate 0 whose torque is capped
at the Coulomb level (sticks below it, slides at it); viscous friction is a pymunk
DampedRotarySpring of stiffness 0 between the same bodies (a rotary damper, solved implicitly).
The coupler's two pivots are taken as frictionless.

Joystick: a tip body (small circle, the only shape that touches the world; its rotation locked
to link 2 by a GearJoint) tied to link 2's end by two DampedSprings, one per axis of link 2's
frame. Each spring is long (spring_length_m, anchored that far behind the tip along its axis),
so it acts along its axis to first order; the reading is the vector sum of the two spring
forces (stiffness x deflection + damping x deflection rate) at the end of the step, in link 2's
frame, which in statics is the force the tip exerts on the environment. It is what an ideal
sensor would read, not exactly the force pymunk applied during the step (Chipmunk applies the
spring force from the start-of-step length and the damping implicitly): in steady contact the
two agree to about 2 mN; in the impact cycles they differ by up to about 1 N at a 15 N peak,
an error of the 0.25 ms step that shrinks with it (tests/test_rig_core.py, convergence).

Elbow stops: a rigid RotaryLimitJoint keeps q2 - q1 within [elbow_min_rad, elbow_max_rad], away
from the parallelogram's change points (0, pi) where it could flip.

Barrier: a static box. `barrier.point_m`/`normal` give the line where the tip's centre stops
(the point the controller's L(q) models); the solid's face lies tip_radius_m in front of it.
Elasticity 0, friction configurable. Only the tip collides; the links have no shapes.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pymunk

from .config import ArmConfig, RigConfig

_TIP_TYPE = 1
_BARRIER_TYPE = 2
# The module whose functions call the collision callback (_post_solve) from C through cffi, inside
# Space.step: cffi prints and drops an exception raised in the callback (rig_sim.node registers it
# with rig_bus.runner, whose signal handler then marks a signal landing there pending).
C_CALLBACK_MODULE = "pymunk._callbacks"


def absolute_inertias(cfg: RigConfig | ArmConfig, include_tip: bool = False, tip_mass_kg: float | None = None
                      ) -> tuple[float, float, float]:
    """I11, I22, I12 of I(q) = [[I11, I12 cos(q2-q1)], [I12 cos(q2-q1), I22]] from the parts, kg m^2.

    I11 = Ic1 + m1 lc1^2 + armature1 + m2 l1^2 + Ic_coupler + m_coupler (l1/2)^2   (coupler turns with q1)
    I22 = Ic2 + m2 lc2^2 + Ic_crank + m_crank lc_crank^2 + armature2 + m_coupler a^2
    I12 = m2 l1 lc2 - m_coupler a l1/2   (the coupler's centre is at -a u2 + l1/2 u1)
    With `include_tip`, the joystick's moving tip (mass m_t) is added as a point at link 2's end:
    + m_t l1^2, + m_t l2^2, + m_t l1 l2.
    """
    arm = cfg.arm if isinstance(cfg, RigConfig) else cfg
    l1, a = arm.l1_m, arm.crank_a_m
    i11 = arm.ic1_kgm2 + arm.m1_kg * arm.lc1_m**2 + arm.armature1_kgm2 + arm.m2_kg * l1**2 \
        + arm.coupler_ic_kgm2 + arm.coupler_m_kg * (l1 / 2.0) ** 2
    i22 = arm.ic2_kgm2 + arm.m2_kg * arm.lc2_m**2 + arm.crank_ic_kgm2 + arm.crank_m_kg * arm.crank_lc_m**2 \
        + arm.armature2_kgm2 + arm.coupler_m_kg * a**2
    i12 = arm.m2_kg * l1 * arm.lc2_m - arm.coupler_m_kg * a * l1 / 2.0
    if include_tip:
        if tip_mass_kg is None:
            if not isinstance(cfg, RigConfig):
                raise ValueError("tip_mass_kg is needed with include_tip when cfg is an ArmConfig")
            tip_mass_kg = cfg.joystick.tip_mass_kg
        m = tip_mass_kg
        i11 += m * l1**2
        i22 += m * arm.l2_m**2
        i12 += m * l1 * arm.l2_m
    return i11, i22, i12


def inverse_kinematics(l1_m: float, l2_m: float, tip_m: tuple[float, float]) -> tuple[float, float]:
    """Absolute angles (q1, q2), rad, that put link 2's end at tip_m, elbow on the side q2 > q1.

    Used only by the simulator to place itself; the controller never solves the geometry.
    """
    x, y = tip_m
    r2 = x * x + y * y
    c = (r2 - l1_m**2 - l2_m**2) / (2.0 * l1_m * l2_m)
    if not -1.0 < c < 1.0:
        raise ValueError(f"tip_m={tip_m} is out of reach (or singular) for l1={l1_m}, l2={l2_m}")
    d = math.acos(c)  # q2 - q1 in (0, pi)
    q1 = math.atan2(y, x) - math.atan2(l2_m * math.sin(d), l1_m + l2_m * math.cos(d))
    return q1, q1 + d


@dataclass(frozen=True)
class MechState:
    """True state at one instant (base frame, SI)."""

    q: np.ndarray          # (q1, q2) rad, continuous (not wrapped)
    qd: np.ndarray         # rad/s
    tip: np.ndarray        # tip body centre, m
    tip_vel: np.ndarray    # m/s
    link_end: np.ndarray   # L(q) = l1 u1 + l2 u2, m
    joystick_link2: np.ndarray  # spring force on the tip in link 2's frame, N


class Mechanism:
    """The pymunk model. `step(dt, tau)` advances one physics step with motor torques tau (N m)."""

    def __init__(self, cfg: RigConfig, q0: tuple[float, float] | None = None, fast: bool = True) -> None:
        """Build the space at rest in pose q0 (default: IK of cfg.initial.tip_m).

        `fast` steps through pymunk's C functions directly (same C calls as the public
        API, without its per-call Python bookkeeping, which we do not use: nothing is
        added or removed during a step). About 2x faster; results are identical.
        """
        self.cfg = cfg
        arm, joy = cfg.arm, cfg.joystick
        if q0 is None:
            q0 = inverse_kinematics(arm.l1_m, arm.l2_m, cfg.initial.tip_m)
        q1, q2 = q0
        l1, l2, a = arm.l1_m, arm.l2_m, arm.crank_a_m
        u1 = pymunk.Vec2d(math.cos(q1), math.sin(q1))
        u2 = pymunk.Vec2d(math.cos(q2), math.sin(q2))

        s = pymunk.Space()
        s.gravity = (0.0, 0.0)
        s.iterations = cfg.physics.iterations
        s.collision_slop = cfg.physics.collision_slop_m
        # Inelastic rigid contact: no bias-driven bounce-back beyond the slop.
        s.damping = 1.0
        s.sleep_time_threshold = math.inf
        self.space = s
        base = s.static_body

        def body(m: float, i: float, pos: pymunk.Vec2d, ang: float, cog: tuple[float, float]) -> pymunk.Body:
            b = pymunk.Body(m, i)
            b.center_of_gravity = cog
            b.angle = ang  # before the position: pymunk turns a body about its centre of gravity
            b.position = pos
            s.add(b)
            return b

        # pymunk's moment is about the centre of gravity; armatures spin on the motor axes
        # with their own centre on the axis, so they add to the central moment of what they drive.
        self.link1 = body(arm.m1_kg, arm.ic1_kgm2 + arm.armature1_kgm2, pymunk.Vec2d(0, 0), q1, (arm.lc1_m, 0.0))
        self.link2 = body(arm.m2_kg, arm.ic2_kgm2, l1 * u1, q2, (arm.lc2_m, 0.0))
        self.crank = body(arm.crank_m_kg, arm.crank_ic_kgm2 + arm.armature2_kgm2, pymunk.Vec2d(0, 0), q2 + math.pi,
                          (arm.crank_lc_m, 0.0))
        self.coupler = body(arm.coupler_m_kg, arm.coupler_ic_kgm2, -a * u2, q1, (l1 / 2.0, 0.0))
        tip_moment = pymunk.moment_for_circle(joy.tip_mass_kg, 0.0, joy.tip_radius_m)
        self.tip = body(joy.tip_mass_kg, tip_moment, l1 * u1 + l2 * u2, q2, (0.0, 0.0))

        self.pivots = [
            pymunk.PivotJoint(base, self.link1, (0, 0), (0, 0)),          # motor 1 axis
            pymunk.PivotJoint(base, self.crank, (0, 0), (0, 0)),          # motor 2 axis
            pymunk.PivotJoint(self.link1, self.link2, (l1, 0), (0, 0)),   # elbow
            pymunk.PivotJoint(self.crank, self.coupler, (a, 0), (0, 0)),  # crank tip
            pymunk.PivotJoint(self.coupler, self.link2, (l1, 0), (-a, 0)),  # rear extension end
        ]
        s.add(*self.pivots)
        s.add(pymunk.GearJoint(self.link2, self.tip, 0.0, 1.0))
        # Elbow stops (rigid): at q2 - q1 = 0 or pi the crank, coupler and link 1 line up and the
        # parallelogram could flip into its crossed mode; on the bench the links collide first.
        # The stop acts on link 2 vs link 1, as the links' own contact would.
        d0 = q2 - q1
        if not arm.elbow_min_rad < d0 < arm.elbow_max_rad:
            raise ValueError(f"initial pose q2 - q1 = {d0:.3f} rad is outside the elbow stops "
                             f"[arm.elbow_min_rad, arm.elbow_max_rad] = [{arm.elbow_min_rad}, {arm.elbow_max_rad}]")
        s.add(pymunk.RotaryLimitJoint(self.link1, self.link2, arm.elbow_min_rad, arm.elbow_max_rad))

        for pv in self.pivots:
            # fraction of a joint's error left after 1 s; pymunk's default (0.9^60) lets the
            # closed parallelogram drift by ~0.1 mm in vigorous motion
            pv.error_bias = cfg.physics.joint_error_bias
        joints = ((base, self.link1), (base, self.crank), (self.link1, self.link2))
        if arm.friction_coulomb_nm > 0.0:
            for ba, bb in joints:
                m = pymunk.SimpleMotor(ba, bb, 0.0)
                m.max_force = arm.friction_coulomb_nm  # for a rotary constraint this caps the torque, N m
                s.add(m)
        if arm.friction_viscous_nms > 0.0:
            for ba, bb in joints:
                # a rotary damper (stiffness 0), solved implicitly in C: no per-step Python torque
                s.add(pymunk.DampedRotarySpring(ba, bb, 0.0, 0.0, arm.friction_viscous_nms))

        R = joy.spring_length_m
        self._spring_anchor_link2 = ((l2 - R, 0.0), (l2, -R))  # x axis, y axis of link 2's frame
        self.springs = [
            pymunk.DampedSpring(self.link2, self.tip, anc, (0, 0), R, joy.stiffness_npm, joy.damping_nspm)
            for anc in self._spring_anchor_link2
        ]
        s.add(*self.springs)

        tip_shape = pymunk.Circle(self.tip, joy.tip_radius_m)
        tip_shape.elasticity = 0.0
        tip_shape.friction = 1.0  # pymunk multiplies the two shapes' coefficients: the barrier's value rules
        tip_shape.collision_type = _TIP_TYPE
        s.add(tip_shape)

        self.barrier_shape = None
        self.barrier_body: pymunk.Body | None = None  # the mounted barrier's body (None: rigid, static)
        if cfg.barrier.enabled:
            nx, ny = cfg.barrier_normal
            n = pymunk.Vec2d(nx, ny)
            t = pymunk.Vec2d(-ny, nx)
            p = pymunk.Vec2d(*cfg.barrier.point_m)
            face = p - joy.tip_radius_m * n
            h, d = cfg.barrier.half_length_m, cfg.barrier.depth_m
            verts = [face - h * t, face + h * t, face + h * t - d * n, face - h * t - d * n]
            owner = s.static_body
            if cfg.barrier.mounted:
                owner = self._mount_barrier(p, n)
                verts = [v - p for v in verts]  # body coordinates: the body sits at point_m, angle 0
            bar = pymunk.Poly(owner, verts)
            bar.elasticity = 0.0
            bar.friction = cfg.barrier.friction
            bar.collision_type = _BARRIER_TYPE
            s.add(bar)
            self.barrier_shape = bar
            s.on_collision(_TIP_TYPE, _BARRIER_TYPE, post_solve=self._post_solve)

        self.impulse_on_barrier = np.zeros(2)  # accumulated since the last reset, N s
        self._peak = cfg.dac.full_scale_nm
        self._wmax = arm.speed_limit_rads
        self._state: MechState | None = None
        self._values: tuple[float, ...] | None = None  # state_values(), cached until the next step
        gx, gy = self.link2.center_of_gravity  # link 2's centre of gravity, body frame (fixed)
        # per spring: its anchor on link 2 and that anchor from link 2's centre of gravity, body frame, m
        self._spring_terms = tuple((ax, ay, ax - gx, ay - gy) for ax, ay in self._spring_anchor_link2)
        joy = cfg.joystick  # and what state_values reads of the (frozen) configuration, once
        self._state_consts = (joy.stiffness_npm, joy.damping_nspm, joy.spring_length_m, arm.l1_m, arm.l2_m)
        s.step(0.0)  # once through the public API: it checks the bodies and settles its queues
        self._lib = None
        if fast:
            try:
                from pymunk._chipmunk import lib  # local import: private to pymunk 7.4; another pymunk falls back

                self._lib = lib
                self._cp_space = s._space
                self._cp_l1 = self.link1._body
                self._cp_cr = self.crank._body
                self._cp_l2 = self.link2._body
                self._cp_tip = self.tip._body
            except (ImportError, AttributeError):  # another pymunk: use the public API
                self._lib = None

    def _mount_barrier(self, p: pymunk.Vec2d, n: pymunk.Vec2d) -> pymunk.Body:
        """The mounted barrier: a body of mount_mass_kg at p that cannot turn (infinite moment), held on
        the normal line through p by a GrooveJoint, on a DampedSpring (mount stiffness and damping)
        along that line to the static base. Both are solved by Chipmunk in C each step (the spring from
        its start-of-step length, the damping implicitly), as the joystick's springs are."""
        b = self.cfg.barrier
        s = self.space
        body = pymunk.Body(b.mount_mass_kg, math.inf)
        body.position = p
        s.add(body)
        d = b.depth_m
        # the groove's ends are stops at +-depth_m along n: far beyond any deflection the spring allows
        groove = pymunk.GrooveJoint(s.static_body, body, p - d * n, p + d * n, (0, 0))
        groove.error_bias = self.cfg.physics.joint_error_bias
        # anchored 2 depth_m behind the face with that rest length: the spring lies on the groove's
        # line, so it acts exactly along n, and it is at rest when the body is at p
        spring = pymunk.DampedSpring(s.static_body, body, p - 2.0 * d * n, (0, 0), 2.0 * d,
                                     b.mount_stiffness_npm, b.mount_damping_nspm)
        s.add(groove, spring)
        self.barrier_body = body
        self._barrier_rest = (float(p.x), float(p.y))
        return body

    def barrier_point_m(self) -> tuple[float, float] | None:
        """Where the mounted barrier's barrier.point_m is now (its body), base frame, m; None if rigid."""
        if self.barrier_body is None:
            return None
        px, py = self.barrier_body.position
        return float(px), float(py)

    def barrier_deflection_m(self) -> float:
        """How far the barrier has moved into itself (along -normal) from its rest place, m; 0 if rigid."""
        if self.barrier_body is None:
            return 0.0
        nx, ny = self.cfg.barrier_normal
        px, py = self.barrier_body.position
        return (self._barrier_rest[0] - px) * nx + (self._barrier_rest[1] - py) * ny

    # ---- stepping ------------------------------------------------------------------------
    def _post_solve(self, arbiter: pymunk.Arbiter, space: pymunk.Space, data: object) -> None:
        j = arbiter.total_impulse  # impulse on the first shape (the tip); the barrier gets -j
        self.impulse_on_barrier[0] -= j.x
        self.impulse_on_barrier[1] -= j.y

    def motor_torque(self, tau_dac: tuple[float, float]) -> tuple[float, float]:
        """Torque the motors deliver for D/A torque tau_dac at their present speeds (speed limit), N m.

        Driving (tau w > 0): |tau| <= peak (1 - |w|/w_max), not below 0. Braking: not limited.
        """
        lib = self._lib
        if lib is not None:
            w1 = lib.cpBodyGetAngularVelocity(self._cp_l1)
            w2 = lib.cpBodyGetAngularVelocity(self._cp_cr)
        else:
            w1 = self.link1.angular_velocity
            w2 = self.crank.angular_velocity
        t1, t2 = tau_dac
        wmax = self._wmax
        if t1 * w1 > 0.0 and wmax != math.inf:
            t1 = math.copysign(min(abs(t1), max(0.0, self._peak * (1.0 - abs(w1) / wmax))), t1)
        if t2 * w2 > 0.0 and wmax != math.inf:
            t2 = math.copysign(min(abs(t2), max(0.0, self._peak * (1.0 - abs(w2) / wmax))), t2)
        return t1, t2

    def step(self, dt_s: float, tau_dac: tuple[float, float]) -> None:
        """One physics step of dt_s with the D/A torques held (speed limit applied)."""
        self.run(1, dt_s, tau_dac)

    def run(self, n: int, dt_s: float, tau_dac: tuple[float, float]) -> None:
        """n physics steps of dt_s with the D/A torques held; the speed limit is re-evaluated each step."""
        self._state = None
        self._values = None
        lib = self._lib
        if lib is None:
            for _ in range(n):
                t1, t2 = self.motor_torque(tau_dac)
                self.link1.torque = t1
                self.crank.torque = t2
                self.space.step(dt_s)
            return
        # the hot loop of the simulator: locals only, pymunk's C functions called directly
        get_w, set_t, cp_step = lib.cpBodyGetAngularVelocity, lib.cpBodySetTorque, lib.cpSpaceStep
        b1, bc, sp = self._cp_l1, self._cp_cr, self._cp_space
        peak, wmax = self._peak, self._wmax
        limited = wmax != math.inf
        d1, d2 = tau_dac
        for _ in range(n):
            t1, t2 = d1, d2
            if limited:
                w1 = get_w(b1)
                if t1 * w1 > 0.0:
                    t1 = math.copysign(min(abs(t1), max(0.0, peak * (1.0 - abs(w1) / wmax))), t1)
                w2 = get_w(bc)
                if t2 * w2 > 0.0:
                    t2 = math.copysign(min(abs(t2), max(0.0, peak * (1.0 - abs(w2) / wmax))), t2)
            set_t(b1, t1)
            set_t(bc, t2)
            cp_step(sp, dt_s)

    # ---- reading ------------------------------------------------------------------------
    def q(self) -> np.ndarray:
        """(q1, q2) rad, continuous."""
        return np.array((self.link1.angle, self.link2.angle))

    def _bodies(self) -> tuple[float, ...]:
        """What the state is computed from, as read from pymunk now: link 1's angle and rate, link 2's
        angle, rate, position and velocity, the tip's position and velocity (floats, base frame)."""
        lib = self._lib
        if lib is not None:  # the C getters the public properties call, without their Vec2d objects
            l1, l2, tb = self._cp_l1, self._cp_l2, self._cp_tip
            p2, v2 = lib.cpBodyGetPosition(l2), lib.cpBodyGetVelocity(l2)
            pt, vt = lib.cpBodyGetPosition(tb), lib.cpBodyGetVelocity(tb)
            return (lib.cpBodyGetAngle(l1), lib.cpBodyGetAngularVelocity(l1), lib.cpBodyGetAngle(l2),
                    lib.cpBodyGetAngularVelocity(l2), p2.x, p2.y, v2.x, v2.y, pt.x, pt.y, vt.x, vt.y)
        b1, b2, tip = self.link1, self.link2, self.tip
        return (b1.angle, b1.angular_velocity, b2.angle, b2.angular_velocity, *b2.position, *b2.velocity,
                *tip.position, *tip.velocity)

    def state_values(self) -> tuple[float, ...]:
        """The true state now as 12 floats (cached until the next step), in MechState's field order:
        q1, q2 (rad), q1', q2' (rad/s), tip x, y (m), tip velocity (m/s), L(q) (m), and the
        joystick's spring force on the tip in link 2's frame (N). Plain floats: this runs at every
        sample, and pymunk's Vec2d and numpy's small arrays cost more than the arithmetic."""
        v = self._values
        if v is not None:
            return v
        q1, w1, ang, w, px, py, vx, vy, bx, by, vbx, vby = self._bodies()
        q2 = ang
        k, c, R, l1, l2 = self._state_consts
        cos, sin = math.cos, math.sin
        ca, sa = cos(ang), sin(ang)
        fx = fy = 0.0
        for ax_l, ay_l, gax, gay in self._spring_terms:
            rx, ry = ca * ax_l - sa * ay_l, sa * ax_l + ca * ay_l   # anchor from link 2's origin, world axes
            # pymunk's body velocity is that of the centre of gravity: v_anchor = v + w x (anchor - cog)
            ox, oy = ca * gax - sa * gay, sa * gax + ca * gay
            vax, vay = vx - w * oy, vy + w * ox
            dx, dy = bx - (px + rx), by - (py + ry)
            length = math.hypot(dx, dy)
            nx, ny = dx / length, dy / length
            rate = (vbx - vax) * nx + (vby - vay) * ny
            f = k * (length - R) + c * rate
            fx -= f * nx
            fy -= f * ny
        c1, s1 = cos(q1), sin(q1)
        c2, s2 = ca, sa  # q2 is link 2's angle
        v = self._values = (q1, q2, w1, w, bx, by, vbx, vby, l1 * c1 + l2 * c2, l1 * s1 + l2 * s2,
                            c2 * fx + s2 * fy, -s2 * fx + c2 * fy)
        return v

    def state(self) -> MechState:
        """The true state now (cached until the next step): state_values() as arrays."""
        if self._state is not None:
            return self._state
        buf = np.array(self.state_values())
        self._state = MechState(q=buf[0:2], qd=buf[2:4], tip=buf[4:6], tip_vel=buf[6:8], link_end=buf[8:10],
                                joystick_link2=buf[10:12])
        return self._state

    def joint_separations(self) -> np.ndarray:
        """Distance between the two anchors of each pivot (5 values), m: the linkage's constraint error."""
        out = []
        for p in self.pivots:
            wa = p.a.local_to_world(p.anchor_a)
            wb = p.b.local_to_world(p.anchor_b)
            out.append((wa - wb).length)
        return np.array(out)

    def parallelogram_error_rad(self) -> float:
        """Angle of the crank off its place (anti-parallel to link 2), rad; non-zero if the linkage flipped."""
        e = self.crank.angle - self.link2.angle - math.pi
        return (e + math.pi) % (2.0 * math.pi) - math.pi
