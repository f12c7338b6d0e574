"""The batch's result: one row per query (its figures, status, error, seconds), written to
summary.parquet as the rows come, and the printed table."""

from __future__ import annotations

import heapq
import os
from array import array
from pathlib import Path
from statistics import median

SUMMARY_COLUMNS = (("route", "string"), ("query", "string"), ("status", "string"), ("error", "string"),
                   ("level", "string"), ("method", "string"), ("recall_at_1", "float64"), ("recall_at_100p", "float64"),
                   ("auc", "float64"), ("seqslam_recall_at_1", "float64"), ("seqslam_auc", "float64"),
                   ("seconds", "float64"), ("done_before", "bool_"), ("report", "string"))


def headline(metrics: dict) -> tuple[str, dict, dict | None]:
    """The recogniser's figures (threshold sweep) and the SeqSLAM-style baseline's, at either level."""
    suffix = "/threshold" if any(k.endswith("/threshold") for k in metrics) else ""
    method = "mcaplace" if f"mcaplace{suffix}" in metrics else "multi"
    return method, metrics[f"{method}{suffix}"], metrics.get(f"seqslam{suffix}")


def row(t: dict, r: dict) -> dict:
    """A query's summary row from its evaluate task's result. Seconds are the query's own chain (its
    conversion, matching and evaluation; the shared training not counted), as measured when each was done."""
    row: dict[str, object] = {name: None for name, _ in SUMMARY_COLUMNS}
    row.update(route=t["route"], query=t["query"], status=r["status"], error=r.get("error", ""),
               report=r.get("path", ""), done_before=bool(r.get("skipped")), seconds=r.get("chain_seconds"))
    if r["status"] == "ok":
        row.update(r["figures"])
    return row


class SummaryWriter:
    """summary.parquet written as the rows come (a row group per ROWS_PER_GROUP rows, then renamed into
    place when the batch ends, finished or not), and what the printed table needs, bounded whatever the
    number of queries: the counts, each answered query's R@1 (a float), and the rows shown (every row up
    to TABLE_ROWS; beyond, the failures and the weakest queries)."""

    ROWS_PER_GROUP = 512
    TABLE_ROWS = 40

    def __init__(self, out_dir):
        import tempfile

        import pyarrow as pa
        import pyarrow.parquet as pq

        from mcaplace.io import store

        self.location = store.join(str(out_dir), "summary.parquet")
        # Beside its final name on a file system (renamed into place); on object storage, here (then put).
        here = Path(tempfile.gettempdir()) if store.is_url(out_dir) else Path(out_dir)
        self.tmp = here / f".summary.parquet.{os.getpid()}.{id(self)}.tmp"
        self.schema = pa.schema([(name, getattr(pa, kind)()) for name, kind in SUMMARY_COLUMNS])
        self.writer = pq.ParquetWriter(self.tmp, self.schema)
        self.queries = self.failed = self.done_before = 0
        self.recalls = array("d")   # each answered query's R@1
        self.shown: list = []       # a heap of (weakness, order, row) for the printed table
        self._pending: list[dict] = []

    def add(self, row: dict) -> None:
        self.queries += 1
        self.failed += row["status"] != "ok"
        self.done_before += bool(row.get("done_before"))
        if row["recall_at_1"] is not None:
            self.recalls.append(row["recall_at_1"])
        # The weakest rows stay: failures first, then the lowest R@1 (order breaks ties: the first come).
        weakness = (row["status"] != "ok", -(row["recall_at_1"] if row["recall_at_1"] is not None else 0.0))
        entry = (weakness, -self.queries, row)
        if len(self.shown) < self.TABLE_ROWS:
            heapq.heappush(self.shown, entry)
        elif entry[:2] > self.shown[0][:2]:
            heapq.heapreplace(self.shown, entry)
        self._pending.append(row)
        if len(self._pending) >= self.ROWS_PER_GROUP:
            self._flush()

    @property
    def rows(self) -> list[dict]:
        """The rows the table shows: all of them in the order they came, or the weakest, weakest first."""
        if self.queries <= self.TABLE_ROWS:
            return [row for *_, row in sorted(self.shown, key=lambda e: -e[1])]
        return [row for *_, row in sorted(self.shown, reverse=True)]

    def _flush(self) -> None:
        import pyarrow as pa

        if self._pending:
            self.writer.write_table(pa.Table.from_pylist(self._pending, schema=self.schema))
            self._pending = []

    def close(self) -> None:
        if self.writer is None:
            return
        from mcaplace.io import store

        self._flush()
        self.writer.close()
        self.writer = None
        if store.is_url(self.location):
            store.publish(self.tmp, self.location)
            self.tmp.unlink(missing_ok=True)
        else:
            os.replace(self.tmp, self.location)


def format_summary(summary: SummaryWriter) -> str:
    """The printed table, one row per query (beyond TABLE_ROWS queries: the failures and the weakest, the
    rest being in summary.parquet), and below it each failure's message (so that the table stays readable
    at hundreds of routes), how many queries an earlier run had finished, and the totals."""
    rows = summary.rows
    # The figures are the threshold sweep over the confidence, at the evaluation's level (in its column).
    head = ("route", "query", "status", "level", "method", "R@1", "R@100P", "AUC", "SeqSLAM R@1", "SeqSLAM AUC", "s")
    body: list[tuple] = []
    notes: list[str] = []
    for r in rows:
        f = lambda v: "-" if v is None else f"{v:.3f}"  # noqa: E731
        if r["status"] == "failed":
            notes.append(f"({len(notes) + 1}) {r['route']} / {Path(r['query']).name}: {r['error']}")
            status = f"failed ({len(notes)})"
        else:
            status = "done before" if r.get("done_before") else r["status"]
        body.append((r["route"], Path(r["query"]).name, status, r["level"] or "-", r["method"] or "-",
                     f(r["recall_at_1"]), f(r["recall_at_100p"]), f(r["auc"]), f(r["seqslam_recall_at_1"]),
                     f(r["seqslam_auc"]), f"{r['seconds']:.1f}" if r["seconds"] is not None else "-"))
    widths = [max(len(str(x[i])) for x in [head, *body]) for i in range(len(head))]
    lines = ["  ".join(str(c).ljust(w) for c, w in zip(row, widths)).rstrip() for row in [head, *body]]
    n = summary.queries
    if n > len(rows):
        lines.insert(0, f"the {len(rows)} weakest of {n} queries (failures first, then the lowest R@1); every "
                        f"query is in {summary.location}")
    if summary.done_before:
        lines.append(f"{summary.done_before} of {n} queries done before, skipped (--overwrite recomputes them)")
    if n > len(rows) or summary.failed:
        lines.append(f"{n} queries: {n - summary.failed} ok, {summary.failed} failed"
                     + (f"; R@1 median {median(summary.recalls):.3f}, lowest {min(summary.recalls):.3f}"
                        if summary.recalls else ""))
    return "\n".join(lines + notes)
