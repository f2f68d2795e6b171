"""SocketCAN link settings: read them (``ip -details -statistics -json link show DEV`` or
sysfs), compare them with can.yaml, and say which command fixes a difference.

python-can's ``socketcan`` interface does not configure the link (bitrate, restart-ms and the
TX queue are the kernel's, set with ``ip link``), so a wrong or missing setting is silent:
a bitrate mismatch looks like "no reply", a missing ``restart-ms`` leaves a bus-off controller
off for good, a down link fails every send with ENETDOWN. Preflight therefore reads every
SocketCAN bus's link first and refuses to start when it differs from the CAN map.

What ``ip -details -json link show can0`` prints (iproute2; the keys read here)::

    [{"ifname": "can0", "flags": ["NOARP", "UP", "LOWER_UP", "ECHO"], "operstate": "UP",
      "txqlen": 10, "link_type": "can",
      "linkinfo": {"info_kind": "can", "info_data": {"state": "ERROR-ACTIVE", "restart_ms": 100,
                   "berr_counter": {"tx": 0, "rx": 0},
                   "bittiming": {"bitrate": 1000000, "sample_point": "0.875", ...}, ...}}}]

``state`` is the controller's: ``ERROR-ACTIVE``, ``ERROR-WARNING``, ``ERROR-PASSIVE``,
``BUS-OFF``, ``STOPPED`` (link down), ``SLEEPING``. With ``-statistics`` the kernel's counts
since the link came up are in ``linkinfo.info_xstats`` (iproute2 ``can_print_xstats``:
``restarts``, ``bus_error``, ``arbitration_lost``, ``error_warning``, ``error_passive``,
``bus_off``). A virtual CAN device (``modprobe vcan``) has ``info_kind: vcan`` and no
controller: no motor can be on it. ``sample_point`` is printed as ``"0.875"`` by older
iproute2 and as a number by newer ones. sysfs (``/sys/class/net/DEV/operstate``,
``tx_queue_len``) has no bitrate or restart-ms, so it is only the fallback for a machine
without ``ip``; then the bitrate is reported as unknown (not as wrong).

What preflight does with a link (:func:`assess_link`): it refuses a missing, down, non-CAN or
virtual interface (unless the motors are simulated), a wrong bitrate / restart-ms /
txqueuelen, a sample point outside the bus's ``sample_point`` range (when the driver reports
it), ERROR-PASSIVE and BUS-OFF, and ERROR-WARNING per can.yaml's ``link.error_warning``; it
warns about error counters above ``link.warn_error_counter`` and about errors since the link
came up (``link.error_history``: or refuses them).
"""
from __future__ import annotations

import json
import shutil
import subprocess
import sys
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from .config import BusConfig

__all__ = ["LinkState", "parse_ip_details", "read_link", "check_link", "fix_command", "LinkReader",
           "restart_link", "assess_link", "link_warnings"]

#: ``reader(device) -> LinkState`` (tests pass recorded ``ip`` output through parse_ip_details)
LinkReader = Callable[[str], "LinkState"]


@dataclass(frozen=True)
class LinkState:
    device: str
    exists: bool
    up: bool | None = None              # administratively up and lower layer up
    operstate: str | None = None
    can_state: str | None = None        # controller state (ERROR-ACTIVE ... BUS-OFF, STOPPED)
    bitrate: int | None = None
    restart_ms: int | None = None
    txqueuelen: int | None = None
    link_type: str | None = None
    tx_errors: int | None = None        # controller error counters (berr_counter)
    rx_errors: int | None = None
    source: str = "ip"
    error: str = ""                     # why it could not be read
    info_kind: str | None = None        # "can" (a controller), "vcan" (virtual: no bus behind it)
    sample_point: float | None = None   # the controller's sample point (fraction of the bit)
    history: tuple[tuple[str, int], ...] = ()   # the kernel's counts since the link came up


def parse_ip_details(text: str, device: str | None = None) -> LinkState:
    """A :class:`LinkState` from the JSON ``ip -details -json link show DEV`` prints."""
    try:
        data = json.loads(text)
    except json.JSONDecodeError as e:
        return LinkState(device or "?", False, error=f"cannot parse ip output: {e}")
    if isinstance(data, dict):
        data = [data]
    if not isinstance(data, list) or not data:
        return LinkState(device or "?", False, error="no such device")
    entry = next((d for d in data if isinstance(d, dict) and (device is None or d.get("ifname") == device)), None)
    if entry is None:
        return LinkState(device or "?", False, error="no such device")
    flags = entry.get("flags") or []
    linkinfo = entry.get("linkinfo") or {}
    info = linkinfo.get("info_data") or {}
    bt = info.get("bittiming") or {}
    berr = info.get("berr_counter") or {}
    xs = linkinfo.get("info_xstats") or {}

    def _int(x):
        return int(x) if isinstance(x, (int, float)) and not isinstance(x, bool) else None

    sp = bt.get("sample_point")
    try:
        sample_point = float(sp) if sp is not None and not isinstance(sp, bool) else None
    except (TypeError, ValueError):
        sample_point = None
    history = tuple((k, _int(xs.get(k)) or 0) for k in ("bus_error", "error_warning", "error_passive", "bus_off",
                                                         "restarts", "arbitration_lost") if k in xs)
    return LinkState(
        device=str(entry.get("ifname", device or "?")), exists=True,
        up="UP" in flags and ("LOWER_UP" in flags or entry.get("operstate") in ("UP", "UNKNOWN")),
        operstate=entry.get("operstate"), can_state=info.get("state"), bitrate=_int(bt.get("bitrate")),
        restart_ms=_int(info.get("restart_ms")), txqueuelen=_int(entry.get("txqlen")),
        link_type=entry.get("link_type"), tx_errors=_int(berr.get("tx")), rx_errors=_int(berr.get("rx")),
        source="ip", info_kind=linkinfo.get("info_kind"), sample_point=sample_point, history=history)


def _read_sysfs(device: str, root: Path = Path("/sys/class/net")) -> LinkState:
    d = root / device
    if not d.exists():
        return LinkState(device, False, source="sysfs", error="no such device")

    def rd(name):
        try:
            return (d / name).read_text().strip()
        except OSError:
            return None

    oper = rd("operstate")
    q = rd("tx_queue_len")
    flags = rd("flags")
    up = bool(int(flags, 16) & 0x1) if flags else None       # IFF_UP
    return LinkState(device, True, up=up and oper not in ("down", "DOWN"), operstate=(oper or "").upper() or None,
                     txqueuelen=int(q) if q and q.isdigit() else None, source="sysfs")


def read_link(device: str, timeout_s: float = 2.0) -> LinkState:
    """Read ``device``'s link with ``ip -details -json link show`` (sysfs if ``ip`` is missing)."""
    ip = shutil.which("ip")
    if ip is None:
        return _read_sysfs(device)
    try:
        out = subprocess.run([ip, "-details", "-statistics", "-json", "link", "show", "dev", device],
                             capture_output=True, text=True, timeout=timeout_s, check=False)
    except (OSError, subprocess.TimeoutExpired) as e:
        st = _read_sysfs(device)
        return st if st.exists else LinkState(device, False, error=f"ip failed: {e}")
    if out.returncode != 0:
        msg = (out.stderr or out.stdout).strip().splitlines()
        return LinkState(device, False, error=msg[0] if msg else f"ip exit code {out.returncode}")
    return parse_ip_details(out.stdout, device)


def restart_link(device: str, timeout_s: float = 0.1) -> str:
    """``ip link set DEV type can restart`` (a manual restart after bus-off, for links with
    ``restart-ms 0``; needs CAP_NET_ADMIN). Returns "" on success, else why it failed."""
    ip = shutil.which("ip")
    if ip is None:
        return "no ip command"
    try:
        out = subprocess.run([ip, "link", "set", device, "type", "can", "restart"], capture_output=True, text=True,
                             timeout=timeout_s, check=False)
    except (OSError, subprocess.TimeoutExpired) as e:
        return str(e)
    return "" if out.returncode == 0 else ((out.stderr or out.stdout).strip() or f"exit code {out.returncode}")


def fix_command(bus: BusConfig, sample_point: float | None = None) -> str:
    """The commands that set ``bus``'s SocketCAN link as the CAN map says (and its sample
    point, when given)."""
    d = bus.channel
    sp = f" sample-point {sample_point:.3f}" if sample_point is not None else ""
    return (f"sudo ip link set {d} down && sudo ip link set {d} type can bitrate {bus.bitrate}{sp} "
            f"restart-ms {bus.restart_ms} && sudo ip link set {d} txqueuelen {bus.txqueuelen} && "
            f"sudo ip link set {d} up")


def check_link(bus: BusConfig, state: LinkState, *, error_warning: str = "refuse", simulated: bool = False) -> list[str]:
    """Differences between the CAN map's ``bus`` and its link ``state`` that refuse a run
    (empty: fine). Each problem names the bus, the device, what was found and the command that
    fixes it. ``error_warning``: can.yaml's ``link.error_warning``; ``simulated``: the motors are
    simulated (a virtual interface is then what is expected)."""
    where = f"bus {bus.name} (socketcan {bus.channel})"
    if not state.exists:
        return [f"{where}: interface not found ({state.error or 'no such device'}): is the adapter plugged in "
                f"and its driver loaded? (`ip link show` lists the interfaces)"]
    found = []
    if state.link_type not in (None, "can"):
        return [f"{where}: not a CAN interface (link type {state.link_type})"]
    if state.info_kind == "vcan" and not simulated:
        return [f"{where}: a virtual CAN interface (vcan): no motor is on it; use --simulate-motors, or the "
                "adapter's real channel (--can-channel)"]
    if state.bitrate is not None and state.bitrate != bus.bitrate:
        found.append(f"bitrate {state.bitrate} (can.yaml: {bus.bitrate})")
    if state.restart_ms is not None and state.restart_ms != bus.restart_ms:
        found.append(f"restart-ms {state.restart_ms} (can.yaml: {bus.restart_ms})")
    if state.txqueuelen is not None and state.txqueuelen != bus.txqueuelen:
        found.append(f"txqueuelen {state.txqueuelen} (can.yaml: {bus.txqueuelen})")
    if state.up is False or state.can_state == "STOPPED":
        found.append("link is DOWN")
    elif state.can_state == "BUS-OFF":
        found.append("controller is BUS-OFF (wiring, termination or bitrate of another node?)")
    elif state.can_state == "ERROR-PASSIVE":
        found.append(f"controller is ERROR-PASSIVE (error counters tx {state.tx_errors}, rx {state.rx_errors}: "
                     "wiring, termination or bitrate of another node?)")
    elif state.can_state == "ERROR-WARNING" and error_warning == "refuse":
        found.append(f"controller is ERROR-WARNING (error counters tx {state.tx_errors}, rx {state.rx_errors}: "
                     "errors on the bus; wiring, termination or bitrate of another node? link.error_warning: warn "
                     "runs anyway)")
    lo, hi = bus.sample_point
    sp = state.sample_point
    if sp is not None and not lo - 1e-9 <= sp <= hi + 1e-9:
        target = 0.75 if bus.bitrate > 800_000 else (0.8 if bus.bitrate > 500_000 else 0.875)
        target = min(max(target, lo), hi)
        found.append(f"sample point {sp:.3f} outside [{lo:g}, {hi:g}] (buses[].sample_point)")
        return [f"{where}: {', '.join(found)}; fix: {fix_command(bus, sample_point=target)}"]
    if not found:
        return []
    return [f"{where}: {', '.join(found)}; fix: {fix_command(bus)}"]


def link_warnings(bus: BusConfig, state: LinkState, *, error_warning: str = "refuse",
                  warn_error_counter: int = 0, error_history: str = "warn") -> list[str]:
    """What is not wrong enough to refuse but must be said: ERROR-WARNING when can.yaml only
    warns on it, error counters above ``warn_error_counter``, errors since the link came up
    (when ``error_history`` is ``warn``)."""
    if not state.exists:
        return []
    where = f"bus {bus.name} (socketcan {bus.channel})"
    out = []
    if state.can_state == "ERROR-WARNING" and error_warning == "warn":
        out.append(f"{where}: controller is ERROR-WARNING (tx {state.tx_errors}, rx {state.rx_errors} errors)")
    counters = [c for c in (state.tx_errors, state.rx_errors) if c is not None]
    if counters and max(counters) > warn_error_counter and state.can_state in (None, "ERROR-ACTIVE"):
        out.append(f"{where}: error counters tx {state.tx_errors}, rx {state.rx_errors} (recent bus errors)")
    if error_history == "warn":
        out.extend(_history(where, state))
    return out


def _history(where: str, state: LinkState) -> list[str]:
    bad = [(k, v) for k, v in state.history if v and k != "arbitration_lost"]
    if not bad:
        return []
    return [f"{where}: since the link came up: " + ", ".join(f"{k.replace('_', '-')} {v}" for k, v in bad)]


def assess_link(bus: BusConfig, state: LinkState, link_cfg=None, *, simulated: bool = False
                ) -> tuple[list[str], list[str]]:
    """``(refusals, warnings)`` of one link, as can.yaml's ``link`` section says (module
    docstring); ``link_cfg`` None: the defaults (refuse ERROR-WARNING, warn about the rest)."""
    ew = getattr(link_cfg, "error_warning", "refuse")
    hist = getattr(link_cfg, "error_history", "warn")
    problems = check_link(bus, state, error_warning=ew, simulated=simulated)
    if hist == "refuse" and state.exists:
        problems += [p + " (link.error_history: refuse; `ip -s -d link show` shows them; a link down and up "
                     "clears them)" for p in _history(f"bus {bus.name} (socketcan {bus.channel})", state)]
    warnings = link_warnings(bus, state, error_warning=ew, warn_error_counter=getattr(link_cfg, "warn_error_counter", 0),
                             error_history=hist)
    return problems, warnings


def is_linux() -> bool:
    return sys.platform.startswith("linux")
