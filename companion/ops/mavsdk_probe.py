"""`deckland check --mavsdk`: the same autopilot seen by MAVSDK, an independent MAVLink client.

Optional (MAVSDK is not installed on the companion by default): without the package the item is a
WARN saying so. Runs after the checklist's own link is closed, on the same local endpoint, so PX4's
latched peer address still reaches it. Every wait is bounded by ``timeout_s``.
"""

from __future__ import annotations

import asyncio
import math
from typing import Any

from companion.ops.checklist import MavsdkObservation

CROSS_CHECK_PARAMS_INT = ("COM_OBL_RC_ACT", "COM_RCL_EXCEPT")
CROSS_CHECK_PARAMS_FLOAT = ("COM_OF_LOSS_T",)


def mavsdk_url(url: str) -> str:
    """The MAVSDK connection URL for a bridge URL (same local endpoint)."""
    from px4_bridge.transport import parse_url

    ep = parse_url(url)
    if ep.scheme == "udp":  # we bound LOCAL_PORT and PX4 answers there: listen on it
        return f"udpin://0.0.0.0:{ep.local_port}"
    if ep.scheme == "udpin":
        return f"udpin://{ep.host}:{ep.port}"
    if ep.scheme == "udpout":
        return f"udpout://{ep.host}:{ep.port}"
    if ep.scheme == "tcp":
        return f"tcpout://{ep.host}:{ep.port}"
    return f"serial://{ep.device}:{ep.baud}"


async def _probe(url: str, timeout_s: float) -> MavsdkObservation:
    from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
    from mavsdk.asyncio.plugins.info import InfoAsync
    from mavsdk.asyncio.plugins.param import ParamAsync
    from mavsdk.asyncio.plugins.telemetry import TelemetryAsync

    async def first(gen: Any) -> Any:
        async for item in gen:
            return item

    details: dict[str, Any] = {"url": url}
    cfg = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
    async with Mavsdk(cfg) as m:
        await m.add_any_connection(url)
        system = await m.first_autopilot(timeout_s=timeout_s)
        if system is None:
            return MavsdkObservation(True, False, f"no autopilot on {url} within {timeout_s:g} s")
        tel = TelemetryAsync(system)
        details["armed"] = await asyncio.wait_for(first(tel.subscribe_armed()), timeout_s)
        mode = await asyncio.wait_for(first(tel.subscribe_flight_mode()), timeout_s)
        details["flight_mode"] = getattr(mode, "name", str(mode))
        battery = await asyncio.wait_for(first(tel.subscribe_battery()), timeout_s)
        if math.isfinite(battery.remaining_percent):
            details["battery_percent"] = round(float(battery.remaining_percent), 1)
        version = await asyncio.wait_for(InfoAsync(system).get_version(), timeout_s)
        details["version"] = f"v{version.flight_sw_major}.{version.flight_sw_minor}.{version.flight_sw_patch}"
        param = ParamAsync(system)
        params: dict[str, float] = {}
        for name in CROSS_CHECK_PARAMS_INT:
            params[name] = float(await asyncio.wait_for(param.get_param_int(name), timeout_s))
        for name in CROSS_CHECK_PARAMS_FLOAT:
            params[name] = float(await asyncio.wait_for(param.get_param_float(name), timeout_s))
        details["params"] = params
    return MavsdkObservation(True, True, "", details)


def probe_mavsdk(url: str, timeout_s: float = 5.0) -> MavsdkObservation:
    """Connect MAVSDK, read a little telemetry, the version and a few parameters; never raises."""
    try:
        import mavsdk.asyncio  # noqa: F401
    except ImportError as exc:
        return MavsdkObservation(False, error=f"mavsdk is not installed ({exc})")
    target = mavsdk_url(url)
    try:
        return asyncio.run(asyncio.wait_for(_probe(target, timeout_s), 4 * timeout_s))
    except (asyncio.TimeoutError, TimeoutError):
        return MavsdkObservation(True, False, f"no answer from {target} within {4 * timeout_s:g} s")
    except Exception as exc:  # MAVSDK's own errors (ParamError, TelemetryError, ...) are results here
        return MavsdkObservation(True, False, f"{type(exc).__name__}: {exc}")
