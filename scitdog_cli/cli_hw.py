"""Hardware commands: ``scitdog preflight`` (torque-off check of every motor)."""
from __future__ import annotations

import click

from .cli import emit_json, load_project, main


@main.command("preflight")
@click.option("--can-config", type=click.Path(dir_okay=False), help="CAN map (default configs/can.yaml)")
@click.option("--can-interface", help="every bus's python-can interface (e.g. virtual); channels stay as configured")
@click.option("--can-channel", "can_channels", multiple=True, metavar="BUS=CHANNEL",
              help="move one bus to another channel (repeatable), e.g. FL=can4")
@click.option("--protocol", "protocols", multiple=True, metavar="[BUS=]NAME",
              help="motor protocol of every bus or of one bus (mit, cubemars, damiao)")
@click.option("--simulate-motors", is_flag=True, help="answer with simulated MIT boards (no hardware)")
@click.option("--json", "as_json", is_flag=True, help="print one JSON object")
def preflight_cmd(can_config, can_interface, can_channels, protocols, simulate_motors, as_json):
    """Check every motor with torque OFF: answers, IDs, directions, positions, limits.

    Sends only exit-motor-mode and zero-torque, zero-gain query frames; never enables a motor.
    Move each joint by hand in +q between two runs to verify directions. On Linux the
    SocketCAN links are checked first (state, bitrate, restart-ms, txqueuelen against
    can.yaml; the fixing `ip link` command is printed). Exit code 4 if any check fails.
    """
    from .errors import HardwareFault
    from .runner.hardware import make_can_backend

    p = load_project()
    backend = make_can_backend(p, can_config=can_config, interface=can_interface, channels=can_channels,
                               protocols=protocols, simulate_motors=simulate_motors, plant="paper")
    try:
        rep = backend.preflight()
    finally:
        backend.shutdown()
    if as_json:
        emit_json(rep)
    else:
        from rich.console import Console
        from rich.table import Table

        t = Table(title="preflight (torque off)")
        for c in ("joint", "bus", "id", "answered", "position [rad]", "velocity [rad/s]", "torque [Nm]", "ok", "reason"):
            t.add_column(c)

        def f(v):
            return "-" if v is None else f"{v:+.3f}"

        for j, m in rep["motors"].items():
            t.add_row(j, str(m["bus"]), str(m["can_id"]), "yes" if m["answered"] else "[red]no[/]",
                      f(m.get("position_rad")), f(m.get("velocity_radps")), f(m.get("torque_Nm")),
                      "[green]ok[/]" if m["plausible"] else "[red]NO[/]", m.get("reason", ""))
        con = Console()
        con.print(t)
        for u in rep.get("unexpected", []):
            con.print(f"unexpected: {u}")
        con.print("[green]preflight passed[/]" if rep["ok"] else "[red]preflight FAILED[/]: " + "; ".join(rep["problems"]))
    if not rep["ok"]:
        raise HardwareFault("preflight failed: " + "; ".join(rep["problems"]))


@main.command("can-bench")
@click.option("--seconds", type=float, default=5.0, show_default=True, help="loop time per configuration")
@click.option("--writer", "writers", multiple=True, type=click.Choice(["sync", "async"]),
              help="log writer(s) to measure (default both)")
@click.option("--disk-load/--no-disk-load", "disk_loads", default=None,
              help="only with / without a parallel process writing + fsyncing 8 MB blocks (default both)")
@click.option("--stall-ms", type=float, default=0.0, show_default=True,
              help="also measure with the log's flush blocking this long once a second (a slow SD card)")
@click.option("--realtime", is_flag=True, help="the control thread with --realtime's measures (SCHED_FIFO, pinning, ...)")
@click.option("--out", "out_dir", type=click.Path(file_okay=False), help="directory for the logs (default: a temp dir)")
@click.option("--json", "as_json", is_flag=True, help="print one JSON object")
def can_bench_cmd(seconds, writers, disk_loads, stall_ms, realtime, out_dir, as_json):
    """Does the 1 kHz CAN loop keep its deadline while logging, with the disk under load?

    Motors answer instantly from an in-process bus (only host work and logging are
    measured); the log is written by the control thread (sync) or by the writer thread
    (async). Prints wake-up lateness, late cycles, cycle work and logging time per configuration.
    """
    from .runner.can_bench import bench_can_logging
    from .runner.hardware import can_config_for

    p = load_project()
    cfg = can_config_for(None, p.root, "virtual")
    rows = []
    setups = [(load, 0.0) for load in ((False, True) if disk_loads is None else (disk_loads,))]
    if stall_ms > 0:
        setups.append((False, stall_ms))
    for load, stall in setups:
        for w in (writers or ("sync", "async")):
            rows.append(bench_can_logging(p.robot, cfg, seconds=seconds, writer=w, disk_load=load, stall_ms=stall,
                                          realtime=realtime, out_dir=out_dir))
    if as_json:
        emit_json({"runs": rows})
        return
    from rich.console import Console
    from rich.table import Table

    t = Table(title=f"CAN loop at 1 kHz with logging ({seconds:g} s each{', --realtime' if realtime else ''})")
    for c in ("writer", "disk", "cycles", "late", "skipped", "wake p50/p99/max [us]", "cycle p50/p99/max [us]",
              "logging p50/p99/max [us]", "dropped rows"):
        t.add_column(c)
    for r in rows:
        disk = "parallel writer" if r["disk_load"] else (f"{r['stall_ms']:g} ms stall/s" if r["stall_ms"] else "idle")
        t.add_row(r["writer"], disk, str(r["cycles"]), str(r["late_cycles"]),
                  str(r["skipped_slots"]), f"{r['wake_p50_us']:.0f} / {r['wake_p99_us']:.0f} / {r['wake_max_us']:.0f}",
                  f"{r['cycle_p50_us']:.0f} / {r['cycle_p99_us']:.0f} / {r['cycle_max_us']:.0f}",
                  f"{r['logging_p50_us']:.0f} / {r['logging_p99_us']:.0f} / {r['logging_max_us']:.0f}",
                  str(r["dropped_rows"]))
    Console().print(t)
