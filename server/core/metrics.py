"""Prometheus metrics of one app, in its own ``CollectorRegistry`` (never the global one, so
several apps in one process, e.g. tests, do not collide)."""
from __future__ import annotations

from prometheus_client import CollectorRegistry, Counter, Gauge, Histogram, generate_latest
from prometheus_client import CONTENT_TYPE_LATEST  # noqa: F401  (re-exported for the route)

_STAGE_BUCKETS = (0.001, 0.0025, 0.005, 0.01, 0.025, 0.05, 0.1, 0.25, 0.5, 1.0, 2.5, 5.0, 10.0)


class Metrics:
    def __init__(self) -> None:
        self.registry = CollectorRegistry(auto_describe=True)
        self.stage_seconds = Histogram(
            "cloudvision_localize_stage_seconds", "Latency of each localize stage",
            ["stage"], buckets=_STAGE_BUCKETS, registry=self.registry)
        self.localize_total = Counter(
            "cloudvision_localize_requests", "Localize requests by map and outcome",
            ["map_id", "outcome"], registry=self.registry)
        self.inflight = Gauge(
            "cloudvision_localize_inflight", "Localize requests in flight",
            registry=self.registry)
        self.pending = Gauge(
            "cloudvision_localize_pending", "Localize requests admitted (body being read, "
            "waiting or running)", registry=self.registry)
        self.loaded_maps = Gauge(
            "cloudvision_loaded_maps", "Prepared maps loaded in memory", registry=self.registry)
        self.loaded_bytes = Gauge(
            "cloudvision_loaded_map_bytes", "Estimated memory of the loaded maps",
            registry=self.registry)
        self.tarpitted_total = Counter(
            "cloudvision_localize_tarpitted", "Invalid localize answers delayed (repeat "
            "offenders, core.offenders)", registry=self.registry)
        self.jobs_total = Counter(
            "cloudvision_ingest_jobs", "Finished ingest jobs by final state", ["state"],
            registry=self.registry)

    def observe_timings(self, timings_ms: dict[str, float]) -> None:
        for stage, ms in timings_ms.items():
            try:
                self.stage_seconds.labels(stage=str(stage)).observe(float(ms) / 1e3)
            except (TypeError, ValueError):
                continue

    def render(self) -> bytes:
        return generate_latest(self.registry)
