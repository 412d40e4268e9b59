"""`hilnav replay play REC`: one replay session from the command line, no API (like gpsfake).

Port forms (``--imu``/``--gnss``/``--can``): ``pty`` (a pseudo-terminal at
``<run dir>/<imu|gnss>``), ``pty:/path/link``, ``/dev/ttyUSB0@1000000`` or any pyserial URL with
``@BAUD``; CAN: ``slcan-pty`` (the virtual CAN adapter at ``<run dir>/can``),
``slcan-pty:/path/link``, ``socketcan:can0`` or any ``<python-can interface>:<channel>``, with
an optional ``@BITRATE``. Without any of the three, every source kind in the recording gets its
default (imu and gnss on ptys, CAN on the virtual adapter).

Fault form (``--fault``, repeatable): ``OUTPUT:KIND[@AT_S[+DURATION_S]][~PROBABILITY][,key=value…]``,
e.g. ``imu:drop@5``, ``imu:stuck_axis@10+2,axis=1``, ``gnss:position_jump@20+5,north_m=50``,
``imu:corrupt_checksum~0.01,seed=3``.
"""

from __future__ import annotations

import argparse
import re
import signal
import sys
import time
from pathlib import Path
from typing import Any

import pydantic

from replay.config import FaultSpec, OutputSpec, ReplayConfigError, SessionConfig, config_error

_FAULT = re.compile(
    r"^(?P<out>[A-Za-z0-9_.-]+):(?P<kind>[a-z_]+)(?:@(?P<at>[0-9.]+)(?:\+(?P<dur>[0-9.]+))?)?"
    r"(?:~(?P<p>[0-9.]+))?(?P<params>(?:,[A-Za-z_]+=[^,]+)*)$"
)


def parse_port(name: str, text: str) -> OutputSpec:
    """An OutputSpec from a command-line port form (see the module docstring)."""
    t = text.strip()
    can = name == "can"
    rate = None
    if "@" in t and not t.startswith(("pty", "slcan-pty")):
        t, _, r = t.rpartition("@")
        try:
            rate = int(float(r))
        except ValueError:
            raise ReplayConfigError(f"--{name} {text}: {r!r} after @ is not a baud/bit rate") from None
    if t in ("pty", "slcan-pty") or t.startswith(("pty:", "slcan-pty:")):
        kind, _, link = t.partition(":")
        if can and kind != "slcan-pty":
            raise ReplayConfigError(f"--can {text}: a CAN output is slcan-pty or <interface>:<channel>")
        if not can and kind != "pty":
            raise ReplayConfigError(f"--{name} {text}: slcan-pty is for --can")
        return OutputSpec(
            name=name,
            kind=kind,
            target=link or None,
            baud=None if can else rate,
            bitrate=rate if can else None,
        )
    if can:
        if ":" not in t:
            raise ReplayConfigError(
                f"--can {text}: give slcan-pty, slcan-pty:/path or <python-can interface>:<channel>"
            )
        return OutputSpec(name=name, kind="can", target=t, bitrate=rate)
    if not rate:
        raise ReplayConfigError(f"--{name} {text}: a serial port needs its baud rate, e.g. {t}@1000000")
    return OutputSpec(name=name, kind="serial", target=t, baud=rate)


def parse_fault(text: str) -> FaultSpec:
    m = _FAULT.match(text.strip())
    if not m:
        raise ReplayConfigError(
            f"--fault {text!r}: expected OUTPUT:KIND[@AT_S[+DURATION_S]][~PROBABILITY][,key=value...]"
        )
    params: dict[str, Any] = {}
    seed = 0
    for kv in filter(None, m["params"].split(",")):
        k, _, v = kv.partition("=")
        try:
            val: Any = float(v) if re.fullmatch(r"-?[0-9.]+(e-?[0-9]+)?", v) else v
        except ValueError:
            val = v
        if isinstance(val, float) and val.is_integer() and "." not in v:
            val = int(val)
        if k == "seed":
            seed = int(val)
        else:
            params[k] = val
    try:
        return FaultSpec(
            output=m["out"],
            kind=m["kind"],
            at_s=None if m["at"] is None else float(m["at"]),
            duration_s=None if m["dur"] is None else float(m["dur"]),
            probability=None if m["p"] is None else float(m["p"]),
            seed=seed,
            params=params,
        )
    except pydantic.ValidationError as exc:
        raise config_error(exc, f"--fault {text!r}") from None


def build_config(args: argparse.Namespace) -> SessionConfig:
    outputs = []
    given = {k: getattr(args, k) for k in ("imu", "gnss", "can") if getattr(args, k)}
    if not given:
        from daq.recording import RecordingReader
        from nav.exceptions import HilnavError

        try:
            kinds = {s.kind for s in RecordingReader(args.recording).sources.values()}
        except HilnavError as exc:
            raise ReplayConfigError(f"recording: {exc}") from None
        if "imu-serial" in kinds:
            given["imu"] = "pty"
        if any(k.startswith("gnss") for k in kinds):
            given["gnss"] = "pty"
        if "can" in kinds:
            given["can"] = "slcan-pty"
    for name, text in given.items():
        outputs.append(parse_port(name, text))
    mapping = {}
    for m in args.map:
        src, sep, out = m.partition("=")
        if not sep or not src or not out:
            raise ReplayConfigError(f"--map {m!r}: expected SOURCE=OUTPUT")
        mapping[src] = out
    faults = [parse_fault(f) for f in args.fault]
    try:
        return SessionConfig(
            recording=Path(args.recording),
            outputs=outputs,
            mapping=mapping,
            rate=args.rate,
            fast=args.fast,
            loop=args.loop,
            start_s=args.start,
            timing=args.timing,
            powerup=args.powerup,
            faults=faults,
            run_dir=Path(args.run_dir) if args.run_dir else None,
            on_end="hold" if getattr(args, "hold", False) else "release",
        )
    except pydantic.ValidationError as exc:
        raise config_error(exc) from None


def _apply_pace(config: SessionConfig, pace: bool) -> SessionConfig:
    if not pace:
        return config
    outs = [o.model_copy(update={"pace_bytes": True}) if o.kind == "pty" else o for o in config.outputs]
    return config.model_copy(update={"outputs": outs})


def status_line(st: dict[str, Any]) -> str:
    parts = [f"{st.get('state')} {st.get('position_s', 0):.2f}/{st.get('duration_s', 0):.2f} s"]
    if st.get("loop_count"):
        parts.append(f"loop {st['loop_count']}")
    for name, o in st.get("outputs", {}).items():
        e = o.get("send_err_us", {})
        parts.append(
            f"{name}: {o.get('frames')} frames, {o.get('unsent')} unsent, {o.get('late')} late, "
            f"err p50/p99/max {e.get('p50')}/{e.get('p99')}/{e.get('max')} us"
            + (f", {o['faults_injected']} faults" if o.get("faults_injected") else "")
        )
    return "; ".join(parts)


def play(args: argparse.Namespace) -> int:
    from replay.session import Session

    config = _apply_pace(build_config(args), args.pace_bytes)

    def on_event(e: dict) -> None:
        if e["kind"] not in ("state",):
            print(
                f"[{e['recording_s']:10.3f} s] {e['kind']} {e.get('output') or ''} {e['detail']}",
                file=sys.stderr,
                flush=True,
            )

    session = Session(config, on_event=on_event)
    stop = {"flag": False}

    def _sig(signum: int, frame: Any) -> None:
        stop["flag"] = True

    old = signal.signal(signal.SIGTERM, _sig)
    try:
        for name, path in session.ports.items():
            dev = session.devices.get(name, "")
            extra = f" ({dev})" if dev and dev != path else ""
            print(f"{name}: {path}{extra}", flush=True)
        for w in session.plan.get("warnings", []):
            print(f"warning: {w}", file=sys.stderr)
        rt = session.status(fresh=True).get("realtime", {})
        if args.wait > 0:
            time.sleep(args.wait)
        session.start()
        st = session.status(fresh=True)
        rt = st.get("realtime", rt)
        notes = "; ".join(rt.get("notes", []))
        print(
            f"playing {config.recording} at rate {config.rate:g}{' (fast)' if config.fast else ''}"
            f"{' looping' if config.loop else ''}; SCHED_FIFO {'on' if rt.get('sched_fifo') else 'off'}"
            f"{f' ({notes})' if notes else ''}",
            flush=True,
        )
        last = time.monotonic()
        while not stop["flag"]:
            if session.wait(0.2):
                break
            if args.status_every > 0 and time.monotonic() - last >= args.status_every:
                last = time.monotonic()
                print(status_line(session.status()), flush=True)
        if config.on_end == "hold" and not stop["flag"]:
            print(status_line(session.status()), flush=True)
            print("holding the ports open (silent); Ctrl-C releases them", flush=True)
            while not stop["flag"]:
                time.sleep(0.2)
    except KeyboardInterrupt:
        pass
    finally:
        signal.signal(signal.SIGTERM, old)
        if session.state in ("running", "paused"):
            session.stop()
        st = session.status(fresh=True)
        session.close()
    print(status_line(st), flush=True)
    return 0 if st.get("state") in ("finished", "stopped") and not st.get("errors") else 1
