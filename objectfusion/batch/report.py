"""The batch report: ``DIR/report.csv`` and ``DIR/report.html``, one row per recording.

Columns: name, spec, status, error, frames, fps, seconds, tracking_failures, surfels, objects,
objects_by_class ("chair:2 cup:1"), ate_rmse_mm (where the dataset has ground truth; empty
otherwise) and the map thumbnail (its path in the CSV; embedded as a PNG data URI in the HTML, so
the page is one self-contained file). Everything is read back from the run folders, so a report
of a re-run batch covers the recordings it skipped as well.
"""

from __future__ import annotations

import base64
import csv
import html
import io
import json
from collections import Counter
from pathlib import Path

from objectfusion.batch.recording import BATCH_RECORD_FILE, THUMBNAIL_FILE, run_status
from objectfusion.batch.specs import Recording
from objectfusion.run_folder.layout import OBJECTS_FILE, SUMMARY_FILE

REPORT_CSV = "report.csv"
REPORT_HTML = "report.html"
COLUMNS = ("name", "spec", "status", "error", "frames", "fps", "seconds", "tracking_failures", "surfels",
           "objects", "objects_by_class", "ate_rmse_mm", "thumbnail")


def _json(path: Path) -> dict:
    try:
        data = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError):
        return {}
    return data if isinstance(data, dict) else {}


def report_row(rec: Recording, folder: Path) -> dict:
    """One recording's row, from its run folder (missing files leave their columns empty)."""
    batch = _json(folder / BATCH_RECORD_FILE)
    summary = _json(folder / SUMMARY_FILE)
    status = run_status(folder)
    if status != "complete":
        status = batch.get("status") or status or "not run"
        if status == "complete":  # batch.json from an earlier run; the summary has gone
            status = "failed"
    objects = _json(folder / OBJECTS_FILE).get("objects", [])
    by_class = Counter(str(o.get("class_name", "?")) for o in objects if isinstance(o, dict))
    ate = batch.get("ate_rmse_m")
    thumb = folder / THUMBNAIL_FILE
    fps = summary.get("fps")
    seconds = summary.get("seconds")
    return {
        "name": rec.name,
        "spec": rec.spec,
        "status": status,
        "error": "" if status == "complete" else (batch.get("error") or summary.get("reason") or ""),
        "frames": summary.get("frames", ""),
        "fps": f"{fps:.2f}" if isinstance(fps, (int, float)) else "",
        "seconds": f"{seconds:.1f}" if isinstance(seconds, (int, float)) else "",
        "tracking_failures": summary.get("tracking_failures", ""),
        "surfels": summary.get("surfels", ""),
        "objects": len(objects) if status == "complete" else "",
        "objects_by_class": " ".join(f"{c}:{n}" for c, n in sorted(by_class.items())),
        "ate_rmse_mm": f"{ate * 1000:.2f}" if isinstance(ate, (int, float)) else "",
        "thumbnail": str(thumb.relative_to(folder.parent)) if thumb.is_file() else "",
        "_traceback": batch.get("traceback") or "",
    }


def write_csv(rows: list[dict], path: Path) -> None:
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=COLUMNS, extrasaction="ignore", lineterminator="\n")
    writer.writeheader()
    writer.writerows(rows)
    _atomic(path, buf.getvalue())


def _atomic(path: Path, text: str) -> None:
    from surfels.trajectory import atomic_write_text

    atomic_write_text(path, text)


def _thumb_html(out_dir: Path, rel: str) -> str:
    if not rel:
        return ""
    data = base64.b64encode((out_dir / rel).read_bytes()).decode("ascii")
    return f'<img alt="top-down map" width="160" src="data:image/png;base64,{data}">'


_STYLE = """
body { font-family: system-ui, sans-serif; margin: 1.5em; color: #222; }
table { border-collapse: collapse; }
th, td { border: 1px solid #ccc; padding: 4px 8px; text-align: left; vertical-align: top; }
th { background: #f0f0f0; }
tr.failed td { background: #fde8e8; }
td.num { text-align: right; font-variant-numeric: tabular-nums; }
.error { color: #a00; max-width: 28em; }
pre { white-space: pre-wrap; font-size: 11px; max-width: 60em; }
"""


def write_html(rows: list[dict], path: Path, title: str) -> None:
    n_ok = sum(r["status"] == "complete" for r in rows)
    head = ("recording", "status", "frames", "fps", "tracking failures", "surfels", "objects", "objects by class",
            "ATE (mm)", "map (top-down)")
    lines = [
        "<!DOCTYPE html>", '<html lang="en"><head><meta charset="utf-8">',
        f"<title>{html.escape(title)}</title><style>{_STYLE}</style></head><body>",
        f"<h1>{html.escape(title)}</h1>",
        f"<p>{n_ok} of {len(rows)} recordings complete"
        + (f", {len(rows) - n_ok} not: {html.escape(', '.join(r['name'] for r in rows if r['status'] != 'complete'))}"
           if n_ok < len(rows) else "") + ".</p>",
        "<table><thead><tr>" + "".join(f"<th>{h}</th>" for h in head) + "</tr></thead><tbody>",
    ]
    for r in rows:
        ok = r["status"] == "complete"
        status = html.escape(r["status"])
        if not ok and r["error"]:
            status += f'<div class="error">{html.escape(r["error"])}</div>'
            if r["_traceback"]:
                status += f"<details><summary>traceback</summary><pre>{html.escape(r['_traceback'])}</pre></details>"
        cells = [
            f"<b>{html.escape(r['name'])}</b><br><small>{html.escape(r['spec'])}</small>", status,
            *(f'<td class="num">{html.escape(str(r[k]))}</td>' for k in ("frames", "fps", "tracking_failures",
                                                                         "surfels", "objects")),
            html.escape(r["objects_by_class"]),
            f'<td class="num">{html.escape(r["ate_rmse_mm"])}</td>',
            _thumb_html(path.parent, r["thumbnail"]),
        ]
        lines.append(f'<tr class="{"ok" if ok else "failed"}">'
                     + "".join(c if c.startswith("<td") else f"<td>{c}</td>" for c in cells) + "</tr>")
    lines += ["</tbody></table>", "</body></html>", ""]
    _atomic(path, "\n".join(lines))


def write_report(recordings: list[Recording], out_dir: Path) -> list[dict]:
    """Write report.csv and report.html for ``recordings`` under ``out_dir``; returns the rows."""
    rows = [report_row(rec, out_dir / rec.name) for rec in recordings]
    write_csv(rows, out_dir / REPORT_CSV)
    write_html(rows, out_dir / REPORT_HTML, f"ObjectFusion batch: {out_dir.resolve().name}")
    return rows
