"""A new controller and a new world, each added in one place (a registered dataclass).

Written here from scratch (not subclasses of jaxbrach's): a model-free PD law on the
synchronisation error, and a level bar written out independently of :class:`jaxbrach.Member`.
Each must run in rollouts, validate before compiling, go through a parameter file and back,
and be refused by name when it is not registered.
"""

import dataclasses
from typing import ClassVar

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxbrach as jb

SC = jb.scenario("swing-up-fl")  # from rest to the first grasp on a level member, ~2 s
CONFIG = dataclasses.replace(SC.config, duration=3.0)


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class SyncPD:
    """``tau = -kp (theta - alpha) - kd (theta' - alpha')`` (N m/rad, N m s/rad), model-free."""

    kind: ClassVar[str] = "sync-pd"
    uses_model: ClassVar[bool] = False
    kp: float = 30.0
    kd: float = 3.0

    def torque(self, terms, q, dq, alpha, dalpha, ddalpha, tau_tail=None):
        return -self.kp * (q[0] + 0.5 * q[1] - alpha) - self.kd * (dq[0] + 0.5 * dq[1] - dalpha)

    def stride_start(self, setting, q, dq):
        return setting


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class LevelBar:
    """A horizontal bar through the first handhold (y = 0), grasped from below within
    ``capture_tol`` (m) at least ``min_stride`` (m) ahead: Member(slope=0) written out."""

    kind: ClassVar[str] = "level-bar"
    capture_tol: float = 0.01
    min_stride: float = 0.1

    def guard(self, gripper, handhold, stride):
        return gripper[1] + self.capture_tol, gripper[0] - handhold[0] >= self.min_stride

    def margin(self, gripper, handhold, stride):
        depth = gripper[1] + self.capture_tol
        return jnp.where(depth < 0, jnp.minimum(depth, gripper[0] - handhold[0] - self.min_stride), -jnp.inf)

    def strike(self, elbow, gripper, handhold):
        return elbow[1] > 0, (gripper[1] > 0) & (gripper[0] > handhold[0])

    def first_handhold(self):
        return jnp.zeros(2)

    def validate(self, name):
        for field in ("capture_tol", "min_stride"):
            if not getattr(self, field) > 0:
                raise jb.InputError(f"{name}.{field}={getattr(self, field)!r} must be > 0")
        return self

    def sketch(self):
        return {"line": {"slope": 0.0, "start": float("-inf")}}


@pytest.fixture(scope="module", autouse=True)
def registered():
    jb.register_controller(SyncPD)
    jb.register_world(LevelBar)
    yield
    del jb.CONTROLLER_TYPES["sync-pd"], jb.WORLDS["level-bar"]


def _summary(sc):
    return jax.tree.map(np.asarray, jb.simulate(sc.config, sc.params(), jnp.asarray(sc.q0)))


def test_new_world_grasps_where_the_level_member_does():
    member = _summary(SC.replace(config=CONFIG, world=jb.Member(slope=0.0)))
    bar = _summary(SC.replace(config=CONFIG, world=LevelBar()))
    assert int(member.strides) == 1 and bool(member.success)
    assert int(bar.strides) == 1 and bool(bar.success)
    np.testing.assert_allclose(bar.grasp_times, member.grasp_times, atol=1e-6)
    np.testing.assert_allclose(bar.grasp_points, member.grasp_points, atol=1e-6)
    np.testing.assert_allclose(bar.final_q, member.final_q, atol=1e-5)


def test_new_controller_and_world_through_a_parameter_file(tmp_path):
    sc = SC.replace(config=CONFIG, world=LevelBar(capture_tol=0.02), controller=SyncPD(kp=40.0, kd=4.0))
    path = tmp_path / "custom.json"
    jb.save_params(path, sc)
    text = path.read_text()
    assert '"kind": "sync-pd"' in text and '"kind": "level-bar"' in text
    back = jb.load_params(path)
    assert back.controller == SyncPD(kp=40.0, kd=4.0) and back.world == LevelBar(capture_tol=0.02)
    assert jb.controller_kind(back.controller) == "sync-pd"
    a, b = _summary(sc), _summary(back)
    assert np.all(np.isfinite(a.final_q)) and float(a.end_time) > 0
    np.testing.assert_array_equal(a.final_q, b.final_q)  # the file reproduces the rollout


def test_new_kinds_are_validated_before_compiling():
    with pytest.raises(jb.InputError, match=r"world.min_stride=-0.1 must be > 0"):
        SC.replace(world=LevelBar(min_stride=-0.1)).validate()
    with pytest.raises(jb.InputError, match=r"controller.kp"):
        SC.replace(controller=SyncPD(kp=-1.0)).validate()


def test_unregistered_or_malformed_kinds_are_refused_by_name():
    @dataclasses.dataclass(frozen=True)
    class Unnamed:
        def guard(self, gripper, handhold, stride): ...

    class Stranger(SyncPD):  # inherits a kind, but a subclass is a kind of its own
        pass

    with pytest.raises(jb.InputError, match="needs a class attribute kind"):
        jb.register_world(Unnamed)
    with pytest.raises(jb.InputError, match="missing: margin"):
        jb.register_world(dataclasses.make_dataclass("Half", [], namespace={"kind": "half", "guard": Unnamed.guard}))
    with pytest.raises(jb.InputError, match="kind 'member' is taken by Member"):
        jb.register_world(
            dataclasses.make_dataclass(
                "Other",
                [],
                namespace={
                    "kind": "member",
                    **{m: Unnamed.guard for m in ("guard", "margin", "strike", "first_handhold", "validate", "sketch")},
                },
            )
        )
    with pytest.raises(jb.InputError, match="controller must be one of .*not Stranger"):
        SC.replace(controller=Stranger()).validate()
    with pytest.raises(jb.InputError, match="not Stranger"):
        jb.controller_kind(Stranger())
