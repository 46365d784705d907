"""Write the attribution report: ``report.html``, ``stats.json``, ``samples.csv`` and PNG figures.

``report.html`` is self-contained (figures embedded as base64 PNG) and puts the model-check
findings first (dead inputs, mis-normalized inputs, expectations), then the figures (the paper's
Fig. 3 boxplots of the share per action group, Figs. 4 / 5 scatterplots of the share against
feature values and against the explained output, mean share with 95 % CI), the t-test, Welch ANOVA
and Games-Howell tables, the Pearson / Spearman tables with strength highlighting (yellow moderate,
red strong, as the paper's Tables 4, 5) and the mutual-information table (Table 3).

Every file is written atomically (temporary file in the same folder, then ``os.replace``).
"""

from __future__ import annotations

import base64
import csv
import html
import io
import json
import os
from collections.abc import Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from mazone.atomic import write_bytes_atomic  # noqa: E402
from mazone.explain.analysis import analysis_features, value_features  # noqa: E402
from mazone.explain.collect import Samples  # noqa: E402
from mazone.explain.stats import strength  # noqa: E402

__all__ = ["atomic_write", "write_report", "write_samples_csv"]

TOP_FEATURES = 12
"""Features shown in the boxplot and CI figures (highest mean share)."""
TOP_SCATTER = 6
"""Scatterplots per figure (strongest Spearman pairs)."""
SCATTER_POINTS = 3000
"""Points drawn per scatterplot (a seeded subsample beyond that)."""


def atomic_write(path: Path, data: bytes | str) -> None:
    """Write ``data`` to ``path`` atomically (:func:`mazone.atomic.write_bytes_atomic`)."""
    write_bytes_atomic(path, data)


def write_samples_csv(samples: Samples, path: Path) -> None:
    """One row per sample: ids, group, actions, outputs, target, delta, obs, raw, attributions."""
    actions = samples.actions.reshape(len(samples), -1)
    header = (
        ["sample", "row", "step", "group"]
        + [f"action_{i}" for i in range(actions.shape[1])]
        + [f"out_{n}" for n in samples.output_names]
        + ["target", "delta"]
        + [f"obs_{n}" for n in samples.feature_names]
        + [f"raw_{n}" for n in samples.feature_names]
        + [f"attr_{n}" for n in samples.feature_names]
        + [f"slot_{k}_id" for k in range(samples.neighbor_ids.shape[1])]
        + [f"slot_{k}_attr" for k in range(samples.slot_attributions.shape[1])]
    )
    numeric = np.concatenate(
        [
            actions.astype(np.float64),
            samples.outputs,
            samples.target_value[:, None],
            samples.delta[:, None],
            samples.obs,
            samples.raw,
            samples.attributions,
        ],
        axis=1,
    )
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(header)
    for i in range(len(samples)):
        writer.writerow(
            [i, int(samples.row[i]), int(samples.step[i]), samples.group_names[samples.groups[i]]]
            + [f"{v:.6g}" for v in numeric[i]]
            + [int(v) for v in samples.neighbor_ids[i]]
            + [f"{v:.6g}" for v in samples.slot_attributions[i]]
        )
    atomic_write(path, buf.getvalue())


def _png(fig: plt.Figure) -> bytes:
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=90)
    plt.close(fig)
    return buf.getvalue()


def _grid(count: int, width: float = 3.4, height: float = 2.8) -> tuple[plt.Figure, np.ndarray]:
    cols = min(3, max(1, count))
    rows = max(1, int(np.ceil(count / cols)))
    fig, axes = plt.subplots(rows, cols, figsize=(width * cols, height * rows), squeeze=False)
    for ax in axes.flat[count:]:
        ax.set_visible(False)
    return fig, axes


def _boxplots(shares: np.ndarray, names: list[str], samples: Samples, top: list[int]) -> bytes:
    fig, axes = _grid(len(top))
    present = [g for g in range(len(samples.group_names)) if np.any(samples.groups == g)]
    for ax, j in zip(axes.flat, top, strict=False):
        data = [shares[samples.groups == g, j] for g in present]
        ax.boxplot(data, showmeans=True, flierprops={"marker": "*", "markersize": 3})
        ax.set_xticks(range(1, len(present) + 1), [samples.group_names[g] for g in present], rotation=30, fontsize=7)
        ax.set_title(names[j], fontsize=9)
        ax.set_ylabel("share", fontsize=8)
    fig.suptitle("Normalized attribution per action group (Fig. 3)")
    return _png(fig)


def _mean_ci(stats: dict, names: list[str], samples: Samples, top: list[int]) -> bytes:
    width_in = min(18.0, max(6.0, 0.25 * len(top) * len(samples.group_names)))
    fig, ax = plt.subplots(figsize=(width_in, 3.6))
    groups = [g for g in samples.group_names if stats["t_tests"][g][names[0]]["n"] >= 2]
    width = 0.8 / max(1, len(groups))
    for k, g in enumerate(groups):
        rows = [stats["t_tests"][g][names[j]] for j in top]
        mean = np.array([r["mean"] for r in rows], dtype=float)
        low = np.array([r["ci_low"] if r["ci_low"] is not None else np.nan for r in rows])
        high = np.array([r["ci_high"] if r["ci_high"] is not None else np.nan for r in rows])
        x = np.arange(len(top)) + (k - (len(groups) - 1) / 2) * width
        ax.bar(x, mean, width, label=g)
        ax.errorbar(x, mean, yerr=[mean - low, high - mean], fmt="none", ecolor="k", lw=0.8)
    ax.axhline(stats["summary"]["mu0"], color="r", lw=0.8, ls="--", label="mu0")
    ax.set_xticks(range(len(top)), [names[j] for j in top], rotation=40, ha="right", fontsize=7)
    ax.set_ylabel("mean share (95 % CI)")
    ax.legend(fontsize=7)
    return _png(fig)


def _subsample(n: int, seed: int = 0) -> np.ndarray:
    if n <= SCATTER_POINTS:
        return np.arange(n)
    return np.sort(np.random.default_rng(seed).choice(n, SCATTER_POINTS, replace=False))


def _scatter(
    pairs: Sequence[tuple[int, np.ndarray, str, float | None]],
    shares: np.ndarray,
    names: list[str],
    samples: Samples,
    title: str,
) -> bytes:
    fig, axes = _grid(len(pairs))
    pick = _subsample(len(samples))
    for ax, (j, x, xlabel, rho) in zip(axes.flat, pairs, strict=False):
        for g, gname in enumerate(samples.group_names):
            sel = pick[samples.groups[pick] == g]
            if sel.size:
                ax.scatter(x[sel], shares[sel, j], s=3, alpha=0.5, label=gname)
        ax.set_xlabel(xlabel, fontsize=8)
        ax.set_ylabel(f"share {names[j]}", fontsize=8)
        if rho is not None:
            ax.set_title(f"Spearman rho = {rho:.2f}", fontsize=8)
    axes.flat[0].legend(fontsize=6, markerscale=3)
    fig.suptitle(title)
    return _png(fig)


def _matrix(rows: list, num_rows: int) -> np.ndarray:
    """A JSON matrix (None = NaN) as a float array [num_rows, cols]."""
    return np.array([[np.nan if v is None else v for v in row] for row in rows], dtype=float).reshape(num_rows, -1)


def _strongest(
    block: dict, rows: list[str], count: int, allowed: np.ndarray, excluded: set[tuple[int, int]]
) -> list[tuple[int, int, float]]:
    """The ``count`` largest-|r| (row, col, r) of the ``"all"`` matrix among ``allowed`` rows."""
    r = _matrix(block["groups"]["all"]["r"], len(rows))
    score = np.nan_to_num(np.abs(r), nan=-1.0)
    score[~allowed, :] = -1.0
    for i, j in excluded:
        score[i, j] = -1.0
    order = np.argsort(-score, axis=None)[:count]
    return [(int(i // r.shape[1]), int(i % r.shape[1]), float(r.flat[i])) for i in order if score.flat[i] >= 0]


def _figures(samples: Samples, stats: dict) -> dict[str, bytes]:
    shares, names, members = analysis_features(samples)
    top = list(np.argsort(-shares.mean(axis=0))[:TOP_FEATURES])
    figs = {
        "fig_boxplots.png": _boxplots(shares, names, samples, top),
        "fig_mean_ci.png": _mean_ci(stats, names, samples, top),
    }
    vidx = value_features(samples)
    # a share against its own feature's value mostly shows IG's (x - baseline) factor: skip
    position = {f: j for j, f in enumerate(vidx)}
    own = {(i, position[m]) for i, ms in enumerate(members) for m in ms if m in position}
    important = shares.mean(axis=0) > stats["summary"]["mu0"]
    if not important.any():
        important[:] = True
    strongest = _strongest(stats["spearman"]["attribution_vs_feature"], names, TOP_SCATTER, important, own)
    if strongest:
        pairs = [(i, samples.raw[:, vidx[j]], samples.feature_names[vidx[j]], rho) for i, j, rho in strongest]
        figs["fig_scatter_values.png"] = _scatter(
            pairs, shares, names, samples, "Share vs another feature's value (Fig. 4)"
        )
    r_out = _matrix(stats["spearman"]["attribution_vs_output"]["groups"]["all"]["r"], len(names))
    target_col = _target_column(samples)
    col = r_out[:, target_col] if r_out.size else np.array([])
    order = [int(i) for i in np.argsort(-np.nan_to_num(np.abs(col), nan=-1.0))[:TOP_SCATTER] if np.isfinite(col[i])]
    if order:
        pairs = [(i, samples.target_value, f"explained output ({samples.explained})", float(col[i])) for i in order]
        figs["fig_scatter_output.png"] = _scatter(pairs, shares, names, samples, "Share vs explained output (Fig. 5)")
    return figs


def _target_column(samples: Samples) -> int:
    """The output column of the explained target (discrete: the most taken action)."""
    if samples.explained_output is not None:
        return samples.explained_output
    return int(np.bincount(samples.groups, minlength=len(samples.output_names)).argmax())


def _e(v: object) -> str:
    return html.escape(str(v))


def _fmt(v: object, digits: int = 3) -> str:
    if v is None:
        return "–"
    if isinstance(v, float):
        return f"{v:.{digits}g}" if abs(v) < 1e-3 and v != 0 else f"{v:.{digits}f}"
    return _e(v)


def _table(header: Sequence[str], rows: Sequence[Sequence[str]], cls: str = "") -> str:
    head = "".join(f"<th>{_e(h)}</th>" for h in header)
    body = "".join("<tr>" + "".join(c if c.startswith("<td") else f"<td>{c}</td>" for c in r) + "</tr>" for r in rows)
    return f'<table class="{cls}"><thead><tr>{head}</tr></thead><tbody>{body}</tbody></table>'


def _corr_cell(r: float | None, p: float | None) -> str:
    band = strength(r)
    cls = {"strong": "strong", "moderate": "moderate"}.get(band or "", "")
    sig = "" if p is None or p < 0.05 else " ns"
    return f'<td class="{cls}{sig}" title="p = {_fmt(p)}">{_fmt(r, 2)}</td>'


def _corr_matrix(block: dict, group: str) -> str:
    g = block["groups"][group]
    rows = [
        [_e(name)] + [_corr_cell(r, p) for r, p in zip(g["r"][i], g["p"][i], strict=True)]
        for i, name in enumerate(block["rows"])
    ]
    return _table(["share \\ value"] + list(block["cols"]), rows, "corr")


def _corr_listing(block: dict, group_names: Sequence[str]) -> str:
    rows = []
    for group in group_names:
        g = block["groups"].get(group)
        if g is None:
            continue
        for i, name in enumerate(block["rows"]):
            for j, col in enumerate(block["cols"]):
                r, p = g["r"][i][j], g["p"][i][j]
                if r is not None and p is not None and p < 0.05 and abs(r) >= 0.4:
                    rows.append([_e(group), _e(name), _e(col), _corr_cell(r, p), _fmt(p)])
    if not rows:
        return "<p>No moderate or strong significant correlation within a group.</p>"
    return _table(["group", "share of", "value of", "coefficient", "p"], rows, "corr")


def _convergence_html(summary: dict) -> str:
    """A line on the IG quadrature: converged everywhere, or how many samples are not (their
    attributions do not sum to the output change: read them with care)."""
    frac = summary.get("ig_converged_fraction")
    if frac is None:
        return ""
    text = (
        f"Integrated Gradients: {100 * frac:.1f} % of the samples converged ({_e(summary['ig_tolerance'])}) "
        f"with {summary['ig_steps']} points, or up to {summary['ig_max_steps']} for the "
        f"{100 * summary['ig_refined_fraction']:.1f} % refined; largest |delta| {_fmt(summary['delta_abs_max'])}."
    )
    if frac < 1.0:
        return f'<p class="bad">{text} Raise --max-steps for the rest.</p>'
    return f'<p class="good">{text}</p>'


def _checks_html(stats: dict) -> str:
    parts = ["<h2>Model checks</h2>", _convergence_html(stats["summary"])]
    dead = stats["dead_inputs"]
    if dead:
        parts.append(
            '<p class="bad">Dead inputs (attribution ~0 on every sample although the '
            "value varies: a blocked gradient?):</p>"
        )
        parts.append(
            _table(
                ["feature", "varying samples", "max share", "value std"],
                [
                    [_e(d["feature"]), _fmt(d["varying_samples"]), _fmt(d["max_share"]), _fmt(d["value_std"])]
                    for d in dead
                ],
            )
        )
    else:
        parts.append('<p class="good">No dead inputs.</p>')
    mis = stats["misnormalized_inputs"]
    if mis:
        parts.append('<p class="bad">Mis-normalized inputs (declared range [-1, 1]):</p>')
        parts.append(
            _table(
                ["feature", "signature", "fraction", "min", "q01", "q99", "max"],
                [
                    [
                        _e(m["feature"]),
                        _e(m["kind"]),
                        _fmt(m["fraction"]),
                        _fmt(m["min"]),
                        _fmt(m["q01"]),
                        _fmt(m["q99"]),
                        _fmt(m["max"]),
                    ]
                    for m in mis
                ],
            )
        )
    else:
        parts.append('<p class="good">No mis-normalized inputs.</p>')
    rows = []
    for e in stats["expectations"]:
        status = e["status"]
        cls = {"pass": "good", "fail": "bad"}.get(status, "")
        rows.append(
            [
                _e(e["description"]),
                f'<td class="{cls}">{_e(status)}</td>',
                _e(e["kind"]),
                _fmt(e["statistic"]),
                _fmt(e["p"]),
                _e(", ".join(e["matched_features"][:6])),
                _e(e["reason"]),
            ]
        )
    parts.append("<h3>Expectations</h3>")
    parts.append(_table(["expectation", "result", "test", "statistic", "p", "features", "note"], rows))
    return "".join(parts)


_CSS = """
body{font-family:sans-serif;margin:1.5em;max-width:1400px}
table{border-collapse:collapse;margin:.5em 0;font-size:12px}
td,th{border:1px solid #ccc;padding:2px 6px;text-align:right}
th{background:#eee} td:first-child{text-align:left}
.strong{background:#f4a3a3}.moderate{background:#fff0a0}.ns{color:#999}
.good{color:#176317;font-weight:bold}.bad{color:#a01010;font-weight:bold}
.sig{font-weight:bold} img{max-width:100%} .scroll{overflow-x:auto}
"""


def _html(samples: Samples, stats: dict, figs: dict[str, bytes]) -> str:
    s = stats["summary"]
    summary = _table(
        ["item", "value"],
        [[_e(k), _e(", ".join(f"{a}: {b}" for a, b in v.items()) if isinstance(v, dict) else v)] for k, v in s.items()],
    )
    group_names = [g for g in samples.group_names if s["groups"].get(g, 0) > 0]
    t_rows = []
    t_groups = ["all"] + group_names
    for f in stats["features"]:
        cells = [_e(f["name"]), _fmt(f["mean_share"])]
        for g in t_groups:
            t = stats["t_tests"][g][f["name"]]
            text = f"{_fmt(t['mean'])} [{_fmt(t['ci_low'])}, {_fmt(t['ci_high'])}] p={_fmt(t['p'], 2)}"
            cells.append(f'<td class="{"sig" if t["significant"] else "ns"}">{text}</td>')
        t_rows.append(cells)
    anova_rows = [
        [_e(f), _fmt(a["F"]), _fmt(a["p"]), _e("yes" if a["significant"] else "no")]
        for f, a in stats["welch_anova"].items()
    ]
    gh_rows = [
        [_e(f), _e(p["a"]), _e(p["b"]), _fmt(p["mean_diff"]), _fmt(p["p"])]
        for f, pairs in stats["games_howell"].items()
        for p in pairs
        if p["significant"]
    ]
    object_rows = [
        [_e(o["slot"]), _fmt(o["occupied_fraction"]), _fmt(o["mean_share_when_occupied"])] for o in stats["objects"]
    ]
    mi_rows = [[_e(r["name"]), _e(r["kind"]), _fmt(r["mi"])] for r in stats["mutual_information"][:20]]
    images = "".join(
        f'<h3>{_e(name)}</h3><img alt="{_e(name)}" src="data:image/png;base64,{base64.b64encode(data).decode()}">'
        for name, data in figs.items()
    )
    return f"""<!DOCTYPE html>
<html><head><meta charset="utf-8"><title>mazone attribution report</title>
<style>{_CSS}</style></head><body>
<h1>Attribution report</h1>
{_checks_html(stats)}
<h2>Summary</h2>{summary}
<h2>Figures</h2>{images}
<h2>Neighbour slots (slot 0 = nearest)</h2>
{_table(["slot", "occupied", "mean share when occupied"], object_rows)}
<h2>One-sided t-tests (H0: mu = {s["mu0"]}, H1: mu &gt; {s["mu0"]}, alpha {s["alpha"]})</h2>
<p>Mean share [95 % CI] and p per action group; bold = significant.</p>
<div class="scroll">{_table(["feature", "mean share"] + t_groups, t_rows)}</div>
<h2>Welch's ANOVA across action groups (features significant in a t-test)</h2>
{_table(["feature", "F", "p", "significant"], anova_rows)}
<h2>Games-Howell post-hoc: significant pairs</h2>
{_table(["feature", "group a", "group b", "mean a - b", "p"], gh_rows)}
<h2>Correlations of the share with feature values (Tables 4, 5)</h2>
<p>Yellow: moderate (0.4 &le; |r| &le; 0.8), red: strong (|r| &gt; 0.8), grey: p &ge; 0.05.</p>
<h3>Pearson, all samples</h3>
<div class="scroll">{_corr_matrix(stats["pearson"]["attribution_vs_feature"], "all")}</div>
<h3>Spearman, all samples</h3>
<div class="scroll">{_corr_matrix(stats["spearman"]["attribution_vs_feature"], "all")}</div>
<h3>Pearson, per action group (moderate and strong, significant)</h3>
{_corr_listing(stats["pearson"]["attribution_vs_feature"], group_names)}
<h3>Spearman, per action group (moderate and strong, significant)</h3>
{_corr_listing(stats["spearman"]["attribution_vs_feature"], group_names)}
<h2>Correlations of the share with the policy outputs</h2>
<h3>Pearson</h3>
<div class="scroll">{_corr_matrix(stats["pearson"]["attribution_vs_output"], "all")}</div>
<h3>Spearman</h3>
<div class="scroll">{_corr_matrix(stats["spearman"]["attribution_vs_output"], "all")}</div>
<h2>Mutual information of the action (Table 3)</h2>
{_table(["variable", "kind", "MI [nats]"], mi_rows)}
</body></html>
"""


def json_safe(obj: object) -> object:
    """``obj`` with every non-finite float (a statistic that is undefined on the data, e.g. a
    t statistic of two constant samples) as ``None``: strict JSON (``NaN`` is not JSON), and a
    report is written even where one statistic could not be computed."""
    if isinstance(obj, dict):
        return {k: json_safe(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [json_safe(v) for v in obj]
    if isinstance(obj, (float, np.floating)):
        return float(obj) if np.isfinite(obj) else None
    return obj


def write_report(samples: Samples, stats: dict, out_dir: str | os.PathLike) -> dict[str, Path]:
    """Write ``report.html``, ``stats.json``, ``samples.csv`` and the PNG figures to ``out_dir``.

    Returns:
        name -> path of every file written.

    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    figs = _figures(samples, stats)
    paths: dict[str, Path] = {}
    for name, data in figs.items():
        atomic_write(out / name, data)
        paths[name] = out / name
    atomic_write(out / "stats.json", json.dumps(json_safe(stats), indent=1, allow_nan=False))
    paths["stats.json"] = out / "stats.json"
    write_samples_csv(samples, out / "samples.csv")
    paths["samples.csv"] = out / "samples.csv"
    atomic_write(out / "report.html", _html(samples, stats, figs))
    paths["report.html"] = out / "report.html"
    return paths
