"""The PX4 parameters this product relies on, as data: what each should be, and why.

From PX4_FACTS.md (failsafes without RC, the land detector on a moving deck) and from what the
mission and the app assume (take-off height, battery threshold). Each rule's ``check(value, cfg)``
returns the status and the words for the checklist line.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

from companion.config.companion import CompanionConfig
from companion.ops.check_items import Status

# --------------------------------------------------------------------------------- parameter rules


Verdict = tuple[Status, str]


@dataclass(frozen=True)
class ParamRule:
    """A PX4 parameter this product needs: ``check(value, cfg)`` -> (status, what is wrong or right)."""

    name: str
    expected: str  # what it should be, in words
    why: str
    check: Callable[[float, CompanionConfig], Verdict]


def _range(lo: float, hi: float, unit: str, bad: Status = Status.FAIL) -> Callable[[float, CompanionConfig], Verdict]:
    def check(v: float, _cfg: CompanionConfig) -> Verdict:
        if lo <= v <= hi:
            return Status.PASS, f"{v:g} {unit}".rstrip()
        return bad, f"{v:g} {unit} is outside [{lo:g}, {hi:g}]".replace("  ", " ")

    return check


def _offboard_loss_t(v: float, cfg: CompanionConfig) -> Verdict:
    """PASS up to 0.5 s; WARN up to 1 s (PX4's default); FAIL beyond. PX4 flies the last body-rate
    setpoint until the offboard loss: after a 3 s uplink outage, 1 s of a 2 rad/s pitch rate flipped
    the vehicle in the fault campaign, 0.5 s left PX4's Land room to recover."""
    status, text = _range(0.01, 1.0, "s")(v, cfg)
    if status is Status.PASS and v > 0.5:
        return Status.WARN, f"{v:g} s: PX4 flies the last body rates that long after the stream stops; 0.5 s or less"
    return status, text


def _obl_rc_act(v: float, _cfg: CompanionConfig) -> Verdict:
    names = {0: "Position", 1: "Altitude", 2: "Stabilized", 3: "Return", 4: "Land", 5: "Hold", 6: "Terminate",
             7: "Disarm"}
    name = names.get(int(v), "unknown")
    if int(v) in (4, 5):
        return Status.PASS, f"{int(v)} ({name})"
    return Status.FAIL, f"{int(v)} ({name}): without RC the offboard-loss action must be 4 Land or 5 Hold"


def _rcl_except(v: float, _cfg: CompanionConfig) -> Verdict:
    if int(v) & 0b100:
        return Status.PASS, f"{int(v)} (bit 2 set: RC loss ignored in offboard)"
    return Status.FAIL, f"{int(v)}: bit 2 not set, the missing RC triggers the RC-loss failsafe in offboard"


def _fail_act_t(v: float, _cfg: CompanionConfig) -> Verdict:
    if 0.0 <= v <= 5.0:
        return Status.PASS, f"{v:g} s"
    return Status.WARN, f"{v:g} s: the vehicle holds this long before the failsafe action (over a moving deck)"


def _disarm_land(v: float, _cfg: CompanionConfig) -> Verdict:
    if v > 0.0:
        return Status.PASS, f"{v:g} s (auto-disarm after a landing PX4 detects, e.g. a Land failsafe on ground)"
    return Status.WARN, f"{v:g}: auto-disarm after landing is off; after a failsafe landing the motors keep idling"


def _disarm_preflight(v: float, cfg: CompanionConfig) -> Verdict:
    if v <= 0.0 or v >= 5.0:
        return Status.PASS, f"{v:g} s" + (" (off)" if v <= 0.0 else "")
    return Status.WARN, f"{v:g} s: PX4 disarms this soon after arming without a takeoff (the mission arms, then " \
                        f"switches to OFFBOARD and takes off)"


def _land_speed(v: float, cfg: CompanionConfig) -> Verdict:
    if v <= 1.0:
        return Status.PASS, f"{v:g} m/s"
    return Status.WARN, f"{v:g} m/s: the Land failsafe descends fast (mission descends at " \
                        f"{cfg.mission.landing_descent_m_s:g} m/s)"


def _lndmc_xy(v: float, _cfg: CompanionConfig) -> Verdict:
    return Status.PASS, (f"{v:g} m/s: on a deck moving faster PX4 never reports landed; the mission stops the "
                         f"motors with the forced disarm (21196)")


def _obc_loss(v: float, _cfg: CompanionConfig) -> Verdict:
    if 0.0 < v <= 5.0:
        return Status.PASS, f"{v:g} s (warning only; the offboard-loss failsafe protects)"
    return Status.WARN, f"{v:g} s: PX4 warns late (or never) about a silent onboard computer"


def _dll_act(v: float, _cfg: CompanionConfig) -> Verdict:
    if int(v) == 0:
        return Status.PASS, "0 (disabled)"
    return Status.WARN, f"{int(v)}: a lost ground-station link would take over from the landing"


def _low_bat_vs_mission(v: float, cfg: CompanionConfig) -> Verdict:
    own = cfg.mission.battery_low_frac
    if own > v:
        return Status.PASS, f"{v:g} (the mission acts first, at {own:g})"
    return Status.WARN, f"{v:g}: PX4's critical battery action comes before the mission's ({own:g})"


def _takeoff_alt(v: float, cfg: CompanionConfig) -> Verdict:
    want = cfg.mission.takeoff_height_m
    if abs(v - want) <= 0.5:
        return Status.PASS, f"{v:g} m"
    return Status.WARN, f"{v:g} m: takeoff without a known home climbs there, the mission expects {want:g} m"


PARAM_RULES: tuple[ParamRule, ...] = (
    ParamRule("COM_OF_LOSS_T", "0 < value <= 0.5 s", "offboard loss detected quickly (a hung control loop stops "
              "the setpoint stream); until then PX4 keeps flying the last body rates", _offboard_loss_t),
    ParamRule("COM_OBL_RC_ACT", "4 (Land) or 5 (Hold)", "the offboard-loss action must not need RC", _obl_rc_act),
    ParamRule("COM_RCL_EXCEPT", "bit 2 set (value & 4)", "the vehicle flies without RC: RC loss is ignored in "
              "offboard", _rcl_except),
    ParamRule("COM_FAIL_ACT_T", "0..5 s", "PX4 holds this long before a failsafe action", _fail_act_t),
    ParamRule("COM_DISARM_LAND", "> 0 s", "auto-disarm after a landing PX4 detects (ground, failsafe Land)",
              _disarm_land),
    ParamRule("COM_DISARM_PRFLT", "<= 0 (off) or >= 5 s", "time between arming and takeoff before PX4 disarms",
              _disarm_preflight),
    ParamRule("MPC_LAND_SPEED", "<= 1.0 m/s", "descent rate of the Land failsafe", _land_speed),
    ParamRule("LNDMC_XY_VEL_MAX", "any (information)", "PX4's land detector works on earth-frame speed: on a "
              "moving deck it never triggers, so the forced disarm stops the motors", _lndmc_xy),
    ParamRule("COM_OBC_LOSS_T", "0 < value <= 5 s", "onboard computer heartbeat loss (warning only)", _obc_loss),
    ParamRule("NAV_DLL_ACT", "0 (disabled)", "a ground-station link loss must not take over the landing", _dll_act),
    ParamRule("BAT_CRIT_THR", "below mission.battery_low_frac", "the mission should land on its own before "
              "PX4's battery failsafe", _low_bat_vs_mission),
    ParamRule("MIS_TAKEOFF_ALT", "mission.takeoff_height_m +- 0.5 m", "NAV_TAKEOFF climbs there when home is "
              "not known yet", _takeoff_alt),
)
