"""Schemathesis against the in-process app: generated requests for every operation of the
published schema (the app's /openapi.json, which tests/server keeps equal to openapi.yaml),
positive and negative data, each answer checked for 5xx and against the schema."""
from __future__ import annotations

import logging
from collections import Counter
from dataclasses import dataclass, field

logger = logging.getLogger(__name__)


@dataclass
class FuzzStats:
    cases: int = 0
    by_operation: Counter = field(default_factory=Counter)
    by_status: Counter = field(default_factory=Counter)
    server_errors: list = field(default_factory=list)  # (operation, status, body)
    violations: list = field(default_factory=list)  # (operation, check failure text)

    def summary(self) -> dict:
        return {"cases": self.cases, "operations": len(self.by_operation),
                "server_errors_5xx": len(self.server_errors),
                "schema_violations": len(self.violations),
                "statuses": dict(sorted(self.by_status.items()))}


def _checks():
    from schemathesis.checks import (
        content_type_conformance,
        not_a_server_error,
        response_headers_conformance,
        response_schema_conformance,
        status_code_conformance,
    )

    return [not_a_server_error, status_code_conformance, content_type_conformance,
            response_headers_conformance, response_schema_conformance]


def run_fuzz(app, headers: dict, cases_per_operation: int, seed: int = 0) -> FuzzStats:
    """``cases_per_operation`` generated cases (half positive, half negative data) for each
    operation of ``app``'s schema, sent in-process with ``headers`` (an API key)."""
    import hypothesis
    from hypothesis import HealthCheck, Phase, given
    from hypothesis.errors import Unsatisfiable
    from schemathesis import GenerationMode
    from schemathesis.core.failures import FailureGroup  # a BaseException
    from schemathesis.openapi import from_asgi

    schema = from_asgi("/openapi.json", app)
    checks = _checks()
    stats = FuzzStats()
    for result in schema.get_all_operations():
        op = result.ok()
        label = f"{op.method.upper()} {op.path}"
        for mode in (GenerationMode.POSITIVE, GenerationMode.NEGATIVE):
            n = cases_per_operation // 2

            @hypothesis.settings(max_examples=n, deadline=None, database=None,
                                 phases=[Phase.generate], derandomize=False,
                                 suppress_health_check=list(HealthCheck))
            @hypothesis.seed(seed)
            @given(case=op.as_strategy(generation_mode=mode))
            def one(case):
                stats.cases += 1
                stats.by_operation[label] += 1
                try:
                    response = case.call(headers=headers)
                except Exception as exc:  # noqa: BLE001 - a transport error is a finding
                    stats.server_errors.append((label, "exception", repr(exc)[:300]))
                    return
                stats.by_status[response.status_code] += 1
                if response.status_code >= 500:
                    stats.server_errors.append((label, response.status_code,
                                                response.text[:300]))
                try:
                    case.validate_response(response, checks=checks)
                except (Exception, FailureGroup) as exc:  # noqa: BLE001 - collect, never shrink
                    stats.violations.append((label, str(exc)[:500]))

            try:
                one()
            except Unsatisfiable:  # nothing to negate (an operation without parameters)
                logger.info("%s: no %s data to generate", label, mode.value)
        logger.info("fuzzed %s: %d cases", label, stats.by_operation[label])
    return stats
