"""Operator views of a running system: `hiermap query node` and `hiermap status`.

Both are plain Zenoh clients: `query node` asks the bayes service's `<p>/<v>/query/node`
queryable; `status` lists liveliness tokens `<p>/*/alive/*` and the latest `Diagnostics` of each
service (every service answers a `get` on its vehicle's diag key).
"""

from __future__ import annotations

from typing import Any

import zenoh

from hiermap.errors import InputError
from schemas import codec
from schemas import messages as m
from services.session import open_session, zenoh_config


class NotAvailable(InputError):
    """The asked service is not running or has nothing to say yet."""


def query_node(vehicle: str, prefix: str, connect: str, timeout_s: float = 5.0) -> Any:
    from schemas.keys import Keys

    keys = Keys(prefix, vehicle)
    with open_session(zenoh_config(connect=connect)) as session:
        errors = []
        for reply in session.get(keys.query_node, timeout=timeout_s):
            if reply.ok is not None:
                return with_verification(
                    session, keys, codec.decode(reply.ok.payload.to_bytes(), m.NodeQueryReply), timeout_s
                )
            errors.append(reply.err.payload.to_string())
    why = errors[0] if errors else f"no bayes service answered on {keys.query_node} within {timeout_s} s"
    raise NotAvailable(
        f"query node: {why} (is `hiermap up` or `hiermap service bayes --vehicle {vehicle}` running?)"
    )


def with_verification(session: zenoh.Session, keys: Any, reply: Any, timeout_s: float) -> Any:
    """`reply` with the `verified_*` fields of the newest Verification (a plain `get` on the verify
    stage's output); unchanged when no verify stage answers."""
    for r in session.get(keys.verify, timeout=timeout_s):
        if r.ok is not None:
            try:
                v = codec.decode(r.ok.payload.to_bytes(), m.Verification)
            except InputError:
                continue
            return reply.model_copy(
                update={"verified_seq": v.seq, "verified_node_id": v.node_id, "verified_score": v.score}
            )
    return reply


def history(
    session: zenoh.Session,
    selector_key: str,
    key: str,
    first: int | None = None,
    last_seq: int | None = None,
    newest: int | None = None,
    timeout_s: float = 30.0,
) -> list[Any]:
    """Messages of `key` journaled by the recorder (`selector_key` = `<p>/<v>/query/history`), in seq
    order. Every reply comes on the same key, so the query must not consolidate (ConsolidationMode.NONE)."""
    params = [f"key={key}"] + [
        f"{n}={v}" for n, v in (("from", first), ("to", last_seq), ("last", newest)) if v is not None
    ]
    out = []
    for reply in session.get(
        f"{selector_key}?{';'.join(params)}", consolidation=zenoh.ConsolidationMode.NONE, timeout=timeout_s
    ):
        if reply.ok is not None:
            out.append(codec.decode_any(reply.ok.payload.to_bytes(), str(reply.ok.encoding)))
    return out


def collect_status(session: zenoh.Session, prefix: str, timeout_s: float = 2.0) -> dict[str, dict[str, Any]]:
    """{"<vehicle>/<service>": {"alive": bool, "diag": Diagnostics | None}}."""
    out: dict[str, dict[str, Any]] = {}
    for reply in session.liveliness().get(f"{prefix}/*/alive/*", timeout=timeout_s):
        if reply.ok is not None:
            parts = str(reply.ok.key_expr).split("/")
            out.setdefault(f"{parts[-3]}/{parts[-1]}", {"alive": True, "diag": None})
    for reply in session.get(
        f"{prefix}/*/diag",
        target=zenoh.QueryTarget.ALL,
        consolidation=zenoh.ConsolidationMode.NONE,
        timeout=timeout_s,
    ):
        if reply.ok is None:
            continue
        try:
            d = codec.decode(reply.ok.payload.to_bytes(), m.Diagnostics)
        except InputError:
            continue
        entry = out.setdefault(f"{d.vehicle}/{d.service}", {"alive": False, "diag": None})
        entry["diag"] = d
    return out


def status_json(status: dict[str, dict[str, Any]]) -> dict[str, Any]:
    out = {}
    for name, entry in sorted(status.items()):
        d = entry["diag"]
        out[name] = {"alive": entry["alive"]}
        if d is not None:
            out[name].update(
                counters=dict(d.counters),
                rejected=dict(d.rejected),
                latency_p50_ms=d.latency_p50_ms,
                latency_p99_ms=d.latency_p99_ms,
            )
    return out


def print_status(prefix: str, connect: str, timeout_s: float = 2.0, as_json: bool = False) -> None:
    import json

    from rich.console import Console

    with open_session(zenoh_config(connect=connect)) as session:
        status = collect_status(session, prefix, timeout_s)
    if as_json:
        print(json.dumps(status_json(status), indent=1))
    else:
        Console(width=max(120, Console().width)).print(status_table(status))
    if not status:
        raise NotAvailable(f"no hiermap service answered under {prefix!r} via {connect}")


def status_table(status: dict[str, dict[str, Any]]) -> Any:
    from rich.table import Table

    table = Table(title="hiermap services")
    for col in ("vehicle", "service", "alive", "processed", "last seq", "rejected", "p50/p99 ms", "counters"):
        table.add_column(col, overflow="fold")
    for name in sorted(status):
        entry = status[name]
        d = entry["diag"]
        vehicle, service = name.split("/", 1)
        alive = "yes" if entry["alive"] else "no"
        if d is None:
            table.add_row(vehicle, service, alive, "", "", "", "", "")
            continue
        c = dict(d.counters)
        rejected = ", ".join(f"{k}={v}" for k, v in d.rejected.items()) or "0"
        shown = ("duplicates", "skipped", "pending", "repairs", "done", "submaps", "relocalized")
        extra = " ".join(f"{k}={c[k]}" for k in shown if c.get(k))
        table.add_row(
            vehicle,
            service,
            alive,
            str(c.get("processed", "")),
            str(c.get("last_seq", "")),
            rejected,
            f"{d.latency_p50_ms:.2f}/{d.latency_p99_ms:.2f}",
            extra,
        )
    return table
