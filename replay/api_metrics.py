"""``/metrics``: the daemon's sessions, outputs and jobs in the Prometheus text format.

A collector (prometheus-client) reads the latest status snapshots at scrape time, so the figures
are exactly what ``GET /sessions/{id}`` shows; counters are per session and output.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Iterator
from typing import TYPE_CHECKING

from prometheus_client import CollectorRegistry
from prometheus_client.core import CounterMetricFamily, GaugeMetricFamily, Metric
from prometheus_client.registry import Collector

if TYPE_CHECKING:
    from replay.daemon import Daemon

SESSION_STATES = ("ready", "running", "paused", "stopped", "finished", "error")
JOB_STATES = ("queued", "running", "succeeded", "failed", "cancelled")

_COUNTERS = (
    ("frames", "hilnav_replay_frames_sent", "Frames sent per output"),
    ("bytes", "hilnav_replay_bytes_sent", "Bytes sent per output"),
    ("unsent", "hilnav_replay_unsent_frames",
     "Frames not delivered: not written (no room) or discarded unread (stale-reader flush)"),
    ("unsent_bytes", "hilnav_replay_unsent_bytes", "Bytes not delivered (as unsent frames)"),
    ("late", "hilnav_replay_late_frames", "Frames sent later than the late threshold"),
    ("faults_injected", "hilnav_replay_faults_injected", "Faults injected per output"),
)


class DaemonCollector(Collector):
    def __init__(self, daemon: Daemon) -> None:
        self.daemon = daemon

    def collect(self) -> Iterator[Metric]:
        d = self.daemon
        with d._lock:
            latest = dict(d.latest)  # live sessions and those ended since the start, until deleted
        states = Counter(st.get("state", "unknown") for st in latest.values())
        g = GaugeMetricFamily("hilnav_replay_sessions", "Sessions of this daemon run by state (live or "
                              "ended, until deleted)", labels=["state"])
        for s in SESSION_STATES:
            g.add_metric([s], states.get(s, 0))
        yield g
        pos = GaugeMetricFamily("hilnav_replay_position_seconds", "Recording time of the session",
                                labels=["session"])
        loops = CounterMetricFamily("hilnav_replay_loops", "Completed loops", labels=["session"])
        for sid, st in latest.items():
            if st.get("position_s") is not None:
                pos.add_metric([sid], float(st["position_s"]))
            loops.add_metric([sid], float(st.get("loop_count") or 0))
        yield pos
        yield loops
        fams = {k: CounterMetricFamily(n, h, labels=["session", "output"]) for k, n, h in _COUNTERS}
        err = GaugeMetricFamily("hilnav_replay_send_error_us", "Send-time error against the schedule, "
                                "microseconds (quantile 1 = max)", labels=["session", "output", "quantile"])
        conn = GaugeMetricFamily("hilnav_replay_reader_connected", "1 when a reader has the port open",
                                 labels=["session", "output"])
        for sid, st in latest.items():
            for out, o in (st.get("outputs") or {}).items():
                for k, fam in fams.items():
                    if o.get(k) is not None:
                        fam.add_metric([sid, out], float(o[k]))
                e = o.get("send_err_us") or {}
                for q, key in (("0.5", "p50"), ("0.99", "p99"), ("1", "max")):
                    if e.get(key) is not None:
                        err.add_metric([sid, out, q], float(e[key]))
                if o.get("reader_connected") is not None:
                    conn.add_metric([sid, out], 1.0 if o["reader_connected"] else 0.0)
        yield from fams.values()
        yield err
        yield conn
        jobs = Counter(j["state"] for j in d.store.jobs(limit=10_000))
        jg = GaugeMetricFamily("hilnav_replay_jobs", "Jobs in the history by state", labels=["state"])
        for s in JOB_STATES:
            jg.add_metric([s], jobs.get(s, 0))
        yield jg
        rec = GaugeMetricFamily("hilnav_replay_recordings", "Recordings in the data directory")
        rec.add_metric([], len(list(d.recordings.glob("*.mcap"))))
        yield rec


def registry_for(daemon: Daemon) -> CollectorRegistry:
    reg = CollectorRegistry(auto_describe=False)
    reg.register(DaemonCollector(daemon))
    return reg
