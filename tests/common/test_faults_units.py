"""Issue 18 faults, the parts that need no bus: string bounds, tag id ranges, parameter ceilings,
stale-input naming, the commander lock, wall-timeout checks."""

from __future__ import annotations

import math
import types
import typing

import msgpack
import pytest
from annotated_types import MaxLen
from pydantic import BaseModel

from schemas import (
    ALL_MESSAGES,
    TEXT_MAX,
    DecodeError,
    ErrorReply,
    Goal,
    Header,
    Pose,
    Result,
    Twist,
    Vector3,
    clip,
    decode,
)
from services.common.protocol import MAX_WALL_TIMEOUT_S, check_wall_timeout
from services.controller.camera import ControllerCamera
from services.controller.params import ParamError, Params
from services.controller.plant import camera_info
from services.controller.stale import stale_reason
from services.controller.validation import GoalInvalid, validate_goal
from services.robot.commander import CommanderLock
from services.sim.simulator import ROBOT_INFO

CAM = ControllerCamera.from_info(camera_info())
P = Params.load(profile="default", environ={})
ROBOT = ROBOT_INFO.model_dump()


def _unbounded_strings(model: type[BaseModel], path: str = "") -> list[str]:
    """Dotted paths of str fields (also inside lists, dicts, unions) without a max_length."""
    out: list[str] = []

    def walk(tp: object, meta: list, where: str) -> None:
        origin = typing.get_origin(tp)
        if origin is typing.Annotated:
            base, *extra = typing.get_args(tp)
            walk(base, meta + [m for x in extra for m in getattr(x, "metadata", [x])], where)
        elif tp is str:
            if not any(isinstance(m, MaxLen) for m in meta):
                out.append(where)
        elif isinstance(tp, type) and issubclass(tp, BaseModel):
            if tp not in seen:
                seen.add(tp)
                out.extend(_unbounded_strings(tp, where + "."))
        elif origin in (list, tuple, dict, typing.Union, types.UnionType) or origin is not None:
            for a in typing.get_args(tp):
                walk(a, [], where + "[]")

    seen: set = set()
    for name, f in model.model_fields.items():
        walk(f.annotation, list(f.metadata), path + name)
    return out


def test_every_string_on_the_wire_is_bounded():
    bad = {m.__name__: _unbounded_strings(m) for m in ALL_MESSAGES}
    assert {k: v for k, v in bad.items() if v} == {}


def test_a_5mb_family_is_refused_with_a_short_reason():
    payload = msgpack.packb({"tag_id": 0, "tag_family": "x" * 5_000_000,
                             "pose": {"position": {"z": 1.0}}})
    with pytest.raises(DecodeError) as exc:
        decode(payload, Goal)
    assert "tag_family" in str(exc.value) and len(str(exc.value)) < 1000


def test_clip_cuts_and_says_so():
    assert clip("abc") == "abc"
    c = clip("y" * 5_000_000)
    assert len(c) == TEXT_MAX and c.endswith("chars cut)")
    ErrorReply(reason=c)
    Result(goal_id="g", status="REJECTED", message=c)  # a clipped reason fits every message


@pytest.mark.parametrize("tag_id,family,rng", [(2**40, "36h11", "0-586"), (2**63, "36h11", "0-586"),
                                               (587, "36h11", "0-586"), (30, "16h5", "0-29"),
                                               (-1, "36h11", "0-586")])
def test_tag_ids_outside_the_family_are_rejected_with_the_range(tag_id, family, rng):
    g = Goal(tag_id=tag_id, tag_family=family, pose=Pose(position=Vector3(z=1.0)))
    with pytest.raises(GoalInvalid, match=rng):
        validate_goal(g, P, CAM)
    validate_goal(Goal(tag_id=586, pose=Pose(position=Vector3(z=1.0))), P, CAM)


def test_speed_parameters_have_the_robots_ceiling():
    p = Params.load(profile="default", environ={})
    p.update({"v_max": 10.0})  # the spec alone lets this through
    clamped = p.apply_ceilings(ROBOT)
    assert clamped == {"v_max": (10.0, ROBOT["max_speed"])} and p["v_max"] == ROBOT["max_speed"]
    for key, value in (("v_max", 10.0), ("search/speed", 2.5), ("w_max", 4.0)):
        with pytest.raises(ParamError, match="exceeds the robot's limit"):
            p.update({key: value})
    assert p.update({"v_max": 1.0}) == {"v_max": 1.0}
    # a copy made for a runtime set keeps the ceilings
    with pytest.raises(ParamError, match="robot/info"):
        Params(p.values, ceilings=p.ceilings).update({"v_max": 2.5})
    # the fast profile (1 m/s) fits the sim's robot
    assert Params.load(profile="fast", environ={}).apply_ceilings(ROBOT) == {}


def test_stale_input_names_the_input_and_its_service():
    sim_dead = stale_reason(5.0, 5.1, 5.0)
    assert "imu" in sim_dead and "camera/image" in sim_dead and "is the robot running" in sim_dead
    assert "is the robot running" in stale_reason(5.0, None, 5.0)
    gone = {"camera": False, "vehicle": False}
    assert "alive/robot" in stale_reason(5.0, 0.1, 5.0, alive=gone, one_process=True)
    det_dead = stale_reason(5.0, 0.05, 5.0)
    assert "tags" in det_dead and "is the detector running" in det_dead and "robot running" not in det_dead
    # a robot of two processes (camera driver + vehicle driver): the part that is gone is named
    cam_gone = stale_reason(5.0, 0.05, 5.0, alive={"camera": False, "vehicle": True}, one_process=False)
    assert "alive/camera" in cam_gone and "camera driver" in cam_gone
    desk = stale_reason(5.0, None, 5.0, alive={"camera": True, "vehicle": False, "detector": True},
                        one_process=False)
    assert "alive/vehicle is gone" in desk and "robot running" not in desk
    det_gone = stale_reason(5.0, None, 5.0, alive={"camera": True, "vehicle": False, "detector": False},
                            one_process=False)
    assert "alive/detector" in det_gone


def twist(commander: str) -> Twist:
    return Twist(header=Header(stamp=0.0, seq=1), linear=Vector3(x=0.9), commander=commander)


def _signed(secret: str, commander: str, nonce: int, vx: float = 0.9) -> Twist:
    from services.robot.commander import twist_mac

    t = twist(commander).model_copy(update={"nonce": nonce, "linear": Vector3(x=vx)})
    return t.model_copy(update={"mac": twist_mac(secret, t)})


def test_commander_lock_grants_the_first_asker_and_obeys_its_macd_commands_only():
    from schemas import LeaseRequest
    from services.robot.commander import request_mac

    now = [0.0]
    lock = CommanderLock(lease_s=2.0, clock=lambda: now[0])
    assert not lock.allows(twist("")) and not lock.allows(twist("a"))  # nobody commands yet
    lock.on_token("ibvs/uav/commander/0-rogue", True)  # a token grants nothing
    assert lock.current is None
    g = lock.on_lease(LeaseRequest(commander="a"))
    assert g.granted and g.holder == "a" and len(bytes.fromhex(g.secret)) == 32 and lock.current == "a"
    refused = lock.on_lease(LeaseRequest(commander="0-rogue"))  # a rogue lease request
    assert not refused.granted and refused.secret == "" and "a holds the robot" in refused.reason
    ok = _signed(g.secret, "a", 1)
    assert lock.allows(ok)
    assert not lock.allows(ok) and lock.replays == 1  # the same command again: a replay
    assert not lock.allows(twist("a")) and lock.bad_mac == 1  # a forged commander field, no MAC
    assert not lock.allows(_signed("ab" * 32, "a", 5)) and lock.bad_mac == 2  # another key
    altered = _signed(g.secret, "a", 6).model_copy(update={"linear": Vector3(x=2.0)})
    assert not lock.allows(altered) and lock.bad_mac == 3  # contents changed after the MAC
    assert lock.allows(_signed(g.secret, "a", 7))
    # renewals are proven by the secret, counters against replays; a stranger cannot renew or release
    assert lock.on_lease(LeaseRequest(commander="a", action="renew", counter=1,
                                      mac=request_mac(g.secret, "renew", "a", 1))).granted
    assert not lock.on_lease(LeaseRequest(commander="a", action="renew", counter=1,
                                          mac=request_mac(g.secret, "renew", "a", 1))).granted
    assert not lock.on_lease(LeaseRequest(commander="a", action="release", counter=9, mac="")).granted
    assert lock.current == "a"
    # an unused lease past lease_s may go to another asker; then the old one's commands are foreign
    now[0] = 2.5
    g2 = lock.on_lease(LeaseRequest(commander="b"))
    assert g2.granted and "expired" in g2.reason and lock.current == "b"
    assert not lock.allows(_signed(g.secret, "a", 8)) and lock.allows(_signed(g2.secret, "b", 1))
    # a takeover always wins (the access list says who may ask it)
    g3 = lock.on_takeover(LeaseRequest(commander="op"))
    assert g3.granted and lock.current == "op" and "from b" in g3.reason
    assert not lock.allows(_signed(g2.secret, "b", 2))
    # the holder's token going away: the next controller to ask gets the lease at once; until then
    # the holder keeps it (a router restart takes every token away: its MAC'd commands still count)
    lock.on_token("ibvs/uav/commander/op", False)
    assert lock.current == "op" and lock.allows(_signed(g3.secret, "op", 1))
    g4 = lock.on_lease(LeaseRequest(commander="b"))
    assert g4.granted and "no token" in g4.reason and lock.current == "b"
    assert not lock.allows(_signed(g3.secret, "op", 2))


def test_a_lease_in_use_does_not_expire():
    from schemas import LeaseRequest

    now = [0.0]
    lock = CommanderLock(lease_s=2.0, clock=lambda: now[0])
    g = lock.on_lease(LeaseRequest(commander="a"))
    for n in range(1, 6):  # a command every 1.5 s, no renewal (a loaded box): still the holder's
        now[0] += 1.5
        assert lock.allows(_signed(g.secret, "a", n))
    assert not lock.on_lease(LeaseRequest(commander="b")).granted


def test_wall_timeouts_no_clock_can_wait_are_refused():
    g = Goal(tag_id=0, pose=Pose(position=Vector3(z=1.0)), timeout_s=1e10)
    assert check_wall_timeout(None, g) == MAX_WALL_TIMEOUT_S  # capped, never an OverflowError
    for bad in (1e10, math.inf, math.nan, 0.0, -1.0):
        with pytest.raises(ValueError):
            check_wall_timeout(bad, g)
    assert check_wall_timeout(30.0, g) == 30.0
