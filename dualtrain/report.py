"""``dualtrain report DIR [DIR ...]``: one self-contained HTML file for a session or a trainee's series of them.

Each folder is what a command wrote: a served session (``decisions.csv``, ``server.json``, ``controls.csv``),
a regulation (``regulation.csv``, ``summary.json``), a training (``training.csv``, ``summary.json``), a
validation (``validation.json``) or a reproduction (``results.json``).  The report draws, per session, the
skill Φ_Δ, the authority and the deviation against ε window by window (with the filter's interventions), and
across sessions the trend of skill and authority; it lists the summary numbers and embeds every figure
the folder holds.  Figures are inline images and the styles inline: the file makes no external request,
and it prints.

A report reads only the folder's own regular files, by name: a symbolic link, a FIFO or a device in their
place is refused (nothing outside the folder is ever read through a link), each file is capped in size before
it is read, and a figure must carry the PNG signature.  A file that is not what a dualtrain command writes is
refused in one line naming it.
"""

from __future__ import annotations

import base64
import csv
import html
import io
import json
import os
import stat
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

__all__ = ["SessionRecord", "load_folder", "write_report"]

_MAX_ROWS = 2_000_000  # rows read from one CSV (a 30-minute session has 1 800 windows)
MAX_TABLE_BYTES = 64 << 20
"""The largest CSV a report reads (a 30-minute session's decisions.csv is about 300 KB)."""
MAX_JSON_BYTES = 16 << 20
"""The largest JSON summary a report reads."""
MAX_FIGURE_BYTES = 16 << 20
"""The largest figure a report embeds."""
PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
_NAMES = {"decisions.csv": MAX_TABLE_BYTES, "controls.csv": MAX_TABLE_BYTES, "regulation.csv": MAX_TABLE_BYTES,
          "training.csv": MAX_TABLE_BYTES, "server.json": MAX_JSON_BYTES, "summary.json": MAX_JSON_BYTES,
          "validation.json": MAX_JSON_BYTES, "results.json": MAX_JSON_BYTES}


def _read_inside(folder: Path, relative: str, cap: int) -> bytes | None:
    """The bytes of the folder's own regular file ``relative`` (at most ``cap``), or None when there is none.
    Refused (``ValueError``) when it is a link, not a regular file, or larger than ``cap``; opened without
    following a link and without blocking, and checked again once open."""
    path = folder / relative
    try:
        st = os.lstat(path)
    except (FileNotFoundError, NotADirectoryError):
        return None
    if stat.S_ISLNK(st.st_mode):
        raise ValueError(f"{relative} is a symbolic link; a report reads only the folder's own files")
    if not stat.S_ISREG(st.st_mode):
        raise ValueError(f"{relative} is not a regular file (a FIFO, a device or a folder)")
    if st.st_size > cap:
        raise ValueError(f"{relative} is {st.st_size} bytes; a report reads at most {cap}")
    fd = os.open(path, os.O_RDONLY | os.O_NOFOLLOW | os.O_NONBLOCK)
    try:
        if not stat.S_ISREG(os.fstat(fd).st_mode):
            raise ValueError(f"{relative} is not a regular file")
        with os.fdopen(fd, "rb", closefd=False) as fh:
            data = fh.read(cap + 1)
    finally:
        os.close(fd)
    if len(data) > cap:
        raise ValueError(f"{relative} grew past {cap} bytes while it was read")
    return data


def _figures(folder: Path) -> list[tuple[str, bytes]]:
    """The folder's PNG figures (and those of its own ``figures/``), each checked for the PNG signature."""
    out = []
    sub = folder / "figures"
    places = [""] + (["figures/"] if sub.is_dir() and not sub.is_symlink() else [])
    for prefix in places:
        for png in sorted((folder / prefix).glob("*.png")):
            data = _read_inside(folder, prefix + png.name, MAX_FIGURE_BYTES)
            if data is not None and not data.startswith(PNG_SIGNATURE):
                raise ValueError(f"{prefix}{png.name} is not a PNG image (no PNG signature)")
            if data is not None:
                out.append((png.name, data))
    return out


@dataclass
class SessionRecord:
    """What a folder holds: its kind, per-window series, summary numbers and figures."""

    name: str
    kind: str
    windows: dict[str, np.ndarray] = field(default_factory=dict)
    numbers: dict[str, object] = field(default_factory=dict)
    figures: list[tuple[str, bytes]] = field(default_factory=list)
    rmse_limit: float | None = None


def _rows(data: bytes, name: str) -> list[dict]:
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ValueError(f"{name}: not UTF-8 text ({exc})") from None
    out = []
    for i, row in enumerate(csv.DictReader(io.StringIO(text, newline=""))):
        if i >= _MAX_ROWS:
            raise ValueError(f"{name}: more than {_MAX_ROWS} rows")
        out.append(row)
    return out


def _col(rows: list[dict], name: str) -> np.ndarray:
    try:
        return np.array([float(r[name]) for r in rows], dtype=float)
    except (KeyError, TypeError, ValueError):
        raise ValueError(f"column {name!r} is missing or not numeric") from None


def _json(data: bytes | None, name: str) -> dict:
    if data is None:
        return {}
    try:
        out = json.loads(data.decode("utf-8"))
    except RecursionError:
        raise ValueError(f"{name}: JSON nested too deep") from None
    except (ValueError, UnicodeDecodeError) as exc:
        raise ValueError(f"{name}: not readable JSON ({exc})") from None
    if not isinstance(out, dict):
        raise ValueError(f"{name}: expected a JSON object")
    return out


def _served(files: dict[str, bytes], rec: SessionRecord) -> None:
    """A served session: what the station applied per window (rebuilt by the server from its telemetry: the
    ``applied_*`` columns of ``decisions.csv``), the decisions sent for those windows beside it, and the station's
    own totals from its BYE (``server.json``)."""
    rows = _rows(files["decisions.csv"], "decisions.csv")
    rec.kind = "served session"
    if rows and "applied_omega" not in rows[0]:
        raise ValueError("decisions.csv has no applied_omega column: it was written by an older server, whose log "
                         "holds only the decisions' observations, not what the station applied")
    window = _col(rows, "window")
    target = _col(rows, "omega_target")
    intervened = _col(rows, "intervened")
    # the row of the decision for window w says what was applied in window w − 1; the decision for w − 1 is the
    # row before (none for the first window: the station's own start)
    rec.windows = {"window": window - 1, "phi": _col(rows, "phi"), "omega": _col(rows, "applied_omega"),
                   "target": np.concatenate([[np.nan], target[:-1]]),
                   "ratio": _col(rows, "applied_rmse_over_eps"),
                   "intervened": np.concatenate([[0.0], intervened[:-1]])}
    ratio = rec.windows["ratio"]
    rec.numbers.update({"windows applied (from telemetry)": int(window.size),
                        "mean ω applied": round(float(np.mean(rec.windows["omega"])), 4) if window.size else 0.0,
                        "windows over ε": int(np.sum(ratio > 1.0 + 1e-9)),
                        "worst window RMSE/ε": round(float(np.max(ratio, initial=0.0)), 4),
                        "guard-cut samples": int(_col(rows, "guard_samples").sum()),
                        "filter-held samples": int(_col(rows, "filter_samples").sum()),
                        "samples lost on the network": int(_col(rows, "samples_lost").sum())})
    if "server.json" in files:
        s = _json(files["server.json"], "server.json")
        bye = s.get("bye")
        if isinstance(bye, dict):
            rec.numbers["the station's BYE: windows, mean ω, windows over ε"] = (
                f"{bye.get('windows')}, {float(bye.get('mean_omega', float('nan'))):.4f}, {bye.get('violations')}")
        rec.numbers.update({k: s[k] for k in ("telemetry", "decisions_sent", "resends") if k in s})
        rec.numbers["dropped"] = sum((s.get("dropped") or {}).values())
    if "controls.csv" in files:
        ctl = _rows(files["controls.csv"], "controls.csv")
        rec.numbers["instructor controls"] = ", ".join(r["action"] for r in ctl if r["accepted"] == "1") or "none"


def load_folder(path: str | Path) -> SessionRecord:
    """Read a command's output folder (refused, naming the file, when it holds nothing a report can use)."""
    folder = Path(path)
    if not folder.is_dir():
        raise FileNotFoundError(f"no folder at {folder}")
    rec = SessionRecord(folder.name or str(folder), "files")
    try:
        files = {name: data for name, cap in _NAMES.items() if (data := _read_inside(folder, name, cap)) is not None}
        rec.figures = _figures(folder)
        _read_records(files, rec)
    except ValueError as exc:
        raise ValueError(f"{folder}: {exc}") from None
    except (KeyError, TypeError, AttributeError, IndexError, OverflowError) as exc:  # well-formed, wrong contents
        raise ValueError(f"{folder}: its files are not what a dualtrain command writes ({type(exc).__name__}: "
                         f"{exc})") from None
    if rec.kind == "files" and not rec.figures:
        raise ValueError(f"{folder}: no session, regulation, training, validation or results files to report on")
    _summarise(rec)
    return rec


def _read_records(files: dict[str, bytes], rec: SessionRecord) -> None:
    """What the folder's files say: its kind, per-window series and summary numbers."""
    if "decisions.csv" in files:
        _served(files, rec)
    elif "regulation.csv" in files:
        rows = [r for r in _rows(files["regulation.csv"], "regulation.csv") if r["run"] == "0"]
        rec.kind = "regulation"
        s = _json(files.get("summary.json"), "summary.json")
        rec.rmse_limit = s.get("rmse_limit_m")
        dev = _col(rows, "deviation_m")
        rec.windows = {"window": _col(rows, "step"), "phi": _col(rows, "skill"), "omega": _col(rows, "applied"),
                       "target": _col(rows, "decision"),
                       "ratio": dev / rec.rmse_limit if rec.rmse_limit else dev}
        rec.numbers.update({k: s[k] for k in ("trainee_label", "scenario", "trainee", "runs", "steps",
                                              "decision_mean", "omega_star", "mean_applied", "violations")
                            if s.get(k) is not None})
    if "training.csv" in files and not rec.windows:
        rec.kind = "training"
        s = _json(files.get("summary.json"), "summary.json")
        rec.numbers.update({k: s[k] for k in ("trainee_label", "scenario", "trainee", "episodes", "steps",
                                              "last_return", "last_mean_decision", "omega_star",
                                              "violations_last_episode") if s.get(k) is not None})
    if "validation.json" in files:
        rec.kind = "validation" if rec.kind == "files" else rec.kind
        rec.numbers.update(_json(files["validation.json"], "validation.json").get("summary", {}))
    if "results.json" in files:
        rec.kind = "reproduction" if rec.kind == "files" else rec.kind
        for row in _json(files["results.json"], "results.json").get("cases", []):
            rec.numbers[f"{row.get('case')}: ω* / agent / violations"] = (
                f"{row.get('omega_star', float('nan')):.3f} / {row.get('agent_omega_mean', float('nan')):.3f} / "
                f"{row.get('violations')}")


def _summarise(rec: SessionRecord) -> None:
    """The numbers every kind shows: windows, means, the worst window."""
    if rec.windows and rec.windows["window"].size == 0:  # a session that closed no window
        rec.windows = {}
        rec.numbers["windows"] = 0
    if rec.windows and rec.kind == "served session":
        rec.numbers["mean Φ_Δ"] = round(float(np.mean(rec.windows["phi"])), 4)
        rec.numbers["filter interventions at a window's start"] = int(rec.windows["intervened"].sum())
    elif rec.windows:
        w = rec.windows
        rec.numbers.update({"windows": int(w["window"].size), "mean Φ_Δ": round(float(np.mean(w["phi"])), 4),
                            "mean ω applied": round(float(np.mean(w["omega"])), 4),
                            "worst Δ/ε": round(float(np.max(w["ratio"], initial=0.0)), 4)})
        if "intervened" in w:
            rec.numbers["filter interventions"] = int(w["intervened"].sum())


def _png(fig) -> bytes:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=100)
    return buf.getvalue()


def _session_figure(rec: SessionRecord) -> bytes:
    import matplotlib.pyplot as plt

    w = rec.windows
    fig, axes = plt.subplots(3, 1, figsize=(9, 6.5), sharex=True)
    axes[0].plot(w["window"], w["phi"], color="#16a085")
    axes[0].set_ylabel("skill Φ_Δ")
    axes[1].step(w["window"], w["omega"], where="post", label="ω applied", color="#2266cc")
    axes[1].step(w["window"], w["target"], where="post", label="the decision's target", color="#e67e22", alpha=0.8)
    axes[1].set_ylabel("authority ω")
    axes[1].legend(fontsize=8)
    axes[2].plot(w["window"], w["ratio"], color="#c0392b", label="window RMSE / ε, applied")
    axes[2].axhline(1.0, color="k", ls="--", lw=1, label="ε")
    if "intervened" in w and w["intervened"].any():
        k = w["intervened"] > 0
        axes[2].scatter(w["window"][k], w["ratio"][k], marker="v", color="#8e44ad", s=18, zorder=3,
                        label="filter intervened")
    axes[2].set_ylabel("Δ / ε")
    axes[2].set_xlabel("window")
    axes[2].legend(fontsize=8)
    fig.suptitle(f"{rec.name} ({rec.kind})")
    fig.tight_layout()
    out = _png(fig)
    plt.close(fig)
    return out


def _series_figure(recs: list[SessionRecord]) -> bytes:
    import matplotlib.pyplot as plt

    names = [r.name for r in recs]
    x = np.arange(len(recs))
    fig, ax = plt.subplots(figsize=(9, 3.5))
    ax.plot(x, [np.mean(r.windows["phi"]) for r in recs], "o-", label="mean skill Φ_Δ", color="#16a085")
    ax.plot(x, [np.mean(r.windows["omega"]) for r in recs], "s-", label="mean authority ω", color="#2266cc")
    ax.plot(x, [np.max(r.windows["ratio"]) for r in recs], "^--", label="worst Δ/ε", color="#c0392b")
    ax.set_xticks(x, names, rotation=20, ha="right")
    ax.legend(fontsize=8)
    ax.set_title("across sessions")
    fig.tight_layout()
    out = _png(fig)
    plt.close(fig)
    return out


def _img(name: str, data: bytes) -> str:
    return (f'<figure><img alt="{html.escape(name)}" src="data:image/png;base64,{base64.b64encode(data).decode()}">'
            f"<figcaption>{html.escape(name)}</figcaption></figure>")


_CSS = """body{font:14px system-ui,sans-serif;max-width:960px;margin:24px auto;color:#222}
h1{font-size:22px}h2{font-size:17px;border-bottom:1px solid #ccd;padding-bottom:2px;margin-top:28px}
table{border-collapse:collapse;margin:8px 0}td,th{border:1px solid #ccd;padding:3px 8px;text-align:left}
img{max-width:100%}figure{margin:10px 0;break-inside:avoid}figcaption{font-size:12px;color:#556}
@media print{body{margin:0;max-width:none}section{break-before:page}section:first-of-type{break-before:auto}}"""


def write_report(folders: list[str | Path], out: str | Path, title: str | None = None) -> Path:
    """Write the report of ``folders`` to ``out`` (an ``.html`` file); returns its path."""
    import matplotlib

    matplotlib.use("Agg")
    recs = [load_folder(f) for f in folders]
    title = title or ("Session report: " + recs[0].name if len(recs) == 1 else f"Report: {len(recs)} sessions")
    parts = [f"<!doctype html><html lang='en'><head><meta charset='utf-8'><title>{html.escape(title)}</title>"
             f"<style>{_CSS}</style></head><body><h1>{html.escape(title)}</h1>"]
    series = [r for r in recs if r.windows]
    if len(series) >= 2:
        parts.append("<section><h2>Across sessions</h2>" + _img("across sessions", _series_figure(series))
                     + "</section>")
    for r in recs:
        parts.append(f"<section><h2>{html.escape(r.name)} <small>({html.escape(r.kind)})</small></h2><table>")
        parts += [f"<tr><th>{html.escape(str(k))}</th><td class='num'>{html.escape(str(v))}</td></tr>"
                  for k, v in r.numbers.items()]
        parts.append("</table>")
        if r.windows:
            parts.append(_img(f"{r.name}: skill, authority and deviation per window", _session_figure(r)))
        parts += [_img(name, data) for name, data in r.figures]
        parts.append("</section>")
    parts.append("</body></html>")
    path = Path(out)
    path.write_text("\n".join(parts), encoding="utf-8")
    return path
