"""Step 7: ``summary.json`` (every number) and ``report.md`` with matplotlib figures (PNG).

Figures per policy: rank-vs-rank and predicted-vs-true scatter (the paper's figure 6) for the
full pipeline (edited observations) and for the detector on real first frames (figure 8 analog);
one bar chart for the targeted-data results (figure 7 analog).
"""
from __future__ import annotations

from pathlib import Path
from typing import Any

from .results import write_json

PAPER = {"hybrid": {"spearman": 0.8, "mean_abs_error": 0.10, "real_spearman": 0.6, "real_mean_abs_error": 0.20},
         "diffusion": {"spearman": 0.7, "mean_abs_error": 0.19, "real_spearman": 0.8, "real_mean_abs_error": 0.21}}


def _fmt(v: Any, nd: int = 2) -> str:
    if v is None:
        return "n/a"
    if isinstance(v, float):
        return f"{v:.{nd}f}"
    return str(v)


def scatter_figure(rec: dict[str, Any], title: str, path: Path) -> Path:
    """Left: true rank vs predicted rank (1 = most adverse); right: predicted vs true success."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = sorted(rec["factors"], key=lambda n: (rec["factors"][n].get("true_rank") or 0, n))
    rows = [rec["factors"][n] for n in names]
    fig, (a, b) = plt.subplots(1, 2, figsize=(10, 4.4))
    n = len(names)
    tr = [r.get("true_rank") for r in rows]
    pr = [r.get("predicted_rank") for r in rows]
    ok = [i for i in range(n) if tr[i] is not None and pr[i] is not None]
    n = max(len(ok), 1)
    a.plot([0.5, n + 0.5], [0.5, n + 0.5], color="0.7", lw=1, ls="--")
    a.scatter([tr[i] for i in ok], [pr[i] for i in ok], color="C0", zorder=3)
    for i in ok:
        a.annotate(names[i], (tr[i], pr[i]), fontsize=7, xytext=(3, 3), textcoords="offset points")
    a.set_xlabel("true rank (1 = most adverse)")
    a.set_ylabel("predicted rank")
    a.set_xlim(0.5, n + 0.5)
    a.set_ylim(0.5, n + 0.5)
    a.set_title(f"ranks: Spearman rho = {_fmt(rec.get('spearman'))}")
    b.plot([0, 1], [0, 1], color="0.7", lw=1, ls="--")
    for i, r in enumerate(rows):
        t, p = r.get("true_success"), r.get("predicted_success")
        if t is None or p is None:
            continue
        xerr = [[t - (r.get("true_ci_low") if r.get("true_ci_low") is not None else t)],
                [(r.get("true_ci_high") if r.get("true_ci_high") is not None else t) - t]]
        yerr = [[p - (r.get("pred_ci_low") if r.get("pred_ci_low") is not None else p)],
                [(r.get("pred_ci_high") if r.get("pred_ci_high") is not None else p) - p]]
        b.errorbar([t], [p], xerr=xerr, yerr=yerr, fmt="o", color="C1", ecolor="0.75", elinewidth=1, capsize=2)
        b.annotate(names[i], (t, p), fontsize=7, xytext=(3, 3), textcoords="offset points")
    b.set_xlim(-0.03, 1.03)
    b.set_ylim(-0.03, 1.03)
    b.set_xlabel("true success rate (cell rollouts, Wilson 95%)")
    b.set_ylabel("predicted success rate 1 - alpha_f")
    b.set_title(f"success: mean abs error = {_fmt(rec.get('mean_abs_error'))}")
    fig.suptitle(title)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path


def targeted_figure(tg: dict[str, Any], path: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    conds = list(tg["conditions"])
    before = [tg["conditions"][c]["before"] for c in conds]
    after = [tg["conditions"][c]["after"] for c in conds]
    x = np.arange(len(conds))
    fig, ax = plt.subplots(figsize=(max(6, 0.7 * len(conds) + 2), 4))
    ax.bar(x - 0.2, before, 0.4, label=f"{tg['policy']} (original)", color="0.6")
    ax.bar(x + 0.2, after, 0.4, label="co-fine-tuned", color="C2")
    for i, c in enumerate(conds):
        kind = tg["conditions"][c]["kind"]
        if kind == "targeted":
            ax.annotate("*", (x[i], max(before[i], after[i]) + 0.02), ha="center")
    ax.set_xticks(x)
    ax.set_xticklabels(conds, rotation=45, ha="right", fontsize=8)
    ax.set_ylim(0, 1.08)
    ax.set_ylabel("success rate")
    ax.set_title("targeted data collection (* = factor with new data)")
    ax.legend(fontsize=8)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path


def build_summary(command: str, cfg_json: dict[str, Any], results: dict[str, Any]) -> dict[str, Any]:
    """summary.json: the required keys first (``policies.NAME.{spearman, mean_abs_error, factors}``)."""
    pols: dict[str, Any] = {}
    for name, truth in results.get("truth", {}).items():
        seeds = [int(x) for e in [truth["nominal"], *truth["factors"].values()] for x in (e.get("seeds") or [])]
        rec: dict[str, Any] = {"truth_source": truth.get("source"),
                               "truth_seeds": f"{min(seeds)}..{max(seeds)}" if seeds else None,
                               "nominal": {k: truth["nominal"].get(k) for k in ("success_rate", "trials", "ci_low", "ci_high")}}
        pred = (results.get("predict") or {}).get("policies", {}).get(name)
        real = (results.get("real") or {}).get(name)
        if pred:
            rec.update(spearman=pred["spearman"], mean_abs_error=pred["mean_abs_error"],
                       detector={k: pred.get(k) for k in ("score", "threshold", "k", "n_nom", "r_nom", "r_nom_source",
                                                          "tau", "n_val", "val_anomaly_rate", "embedding_dim",
                                                          "detector_notes")},
                       ranking=pred.get("ranking"))
        factors = {}
        for f, t in truth["factors"].items():
            row = {"true_success": t.get("success_rate"), "trials": t.get("trials"),
                   "true_ci_low": t.get("ci_low"), "true_ci_high": t.get("ci_high")}
            if pred and f in pred["factors"]:
                p = pred["factors"][f]
                row.update(predicted_success=p.get("predicted_success"), pred_ci_low=p.get("pred_ci_low"),
                           pred_ci_high=p.get("pred_ci_high"), n_edited=p.get("n_edited"),
                           n_discarded=p.get("n_discarded"))
            if real and f in real["factors"]:
                row["real_frames_predicted_success"] = real["factors"][f].get("predicted_success")
            factors[f] = row
        rec["factors"] = factors
        rec["baselines"] = trivial_baselines(truth)
        if real:
            rec["real_frames"] = {"spearman": real["spearman"], "mean_abs_error": real["mean_abs_error"],
                                  "tau": real.get("tau"), "nominal": real.get("nominal_real"),
                                  "n_frames": real.get("n_frames"),
                                  "seed_overlap_with_s_nom": real.get("seed_overlap_with_s_nom")}
            rec["diagnostics"] = real.get("diagnostics")
        ab = (results.get("ablation") or {}).get(name)
        if ab:
            rec["ablation"] = {"edited": ab["edited"], "real": ab["real"], "variants": ab["variants"],
                               "best_edited": ab["best_edited"], "best_real": ab["best_real"]}
        rec["paper"] = PAPER.get(name)
        pols[name] = rec
    summary = {"policies": pols, "command": command, "preset": cfg_json.get("preset"), "config": cfg_json,
               "steps": results.get("steps", {})}
    if results.get("predict"):
        summary["pipeline"] = {"n_nominal_set": results["predict"].get("n_nominal_set"),
                               "n_val": results["predict"].get("n_val"), "stats": results["predict"].get("stats")}
    if results.get("targeted"):
        summary["targeted"] = results["targeted"]
    return summary


def trivial_baselines(truth: dict[str, Any]) -> dict[str, Any]:
    """Mean absolute error of predictors that ignore the observations: R_nom for every factor (no
    factor matters) and 0 for every factor (every factor breaks the policy). A detector's error means
    little unless it beats both; their Spearman rho is undefined (constant predictions)."""
    true = [float(t["success_rate"]) for t in truth["factors"].values() if t.get("success_rate") is not None]
    r_nom = float(truth["nominal"]["success_rate"])
    if not true:
        return {}
    return {"predict_r_nom": {"mean_abs_error": sum(abs(r_nom - t) for t in true) / len(true), "value": r_nom},
            "predict_zero": {"mean_abs_error": sum(true) / len(true), "value": 0.0}}


def render(out: Path, summary: dict[str, Any], results: dict[str, Any]) -> dict[str, Path]:
    """Write figures, summary.json and report.md into ``out``; returns the written paths."""
    figs: dict[str, Path] = {}
    fdir = out / "figures"
    for name in summary["policies"]:
        pred = (results.get("predict") or {}).get("policies", {}).get(name)
        if pred:
            figs[f"{name}_pipeline"] = scatter_figure(pred, f"{name}: RoboART predictions (edited observations)",
                                                      fdir / f"{name}_pipeline.png")
        real = (results.get("real") or {}).get(name)
        if real:
            figs[f"{name}_real"] = scatter_figure(real, f"{name}: anomaly detector on real first frames",
                                                  fdir / f"{name}_real_frames.png")
    if results.get("targeted"):
        figs["targeted"] = targeted_figure(results["targeted"], fdir / "targeted.png")
    summary["figures"] = {k: str(v.relative_to(out)) for k, v in figs.items()}
    write_json(out / "summary.json", summary)
    (out / "report.md").write_text(markdown(summary, results))
    return {"summary": out / "summary.json", "report": out / "report.md", **figs}


def markdown(s: dict[str, Any], results: dict[str, Any]) -> str:
    L: list[str] = ["# RoboART in the sim cell: the paper's section 5, reproduced", ""]
    L += ["Produced by:", "", "```", s["command"], "```", "",
          f"Preset `{s['preset']}`; steps: " + ", ".join(f"{k} ({v})" for k, v in s.get("steps", {}).items()), ""]
    cfg = s["config"]
    truth_txt = "; ".join(f"{n}: {p.get('truth_source')}, {p['nominal']['trials']} nominal trials, "
                          f"{min((f.get('trials') or 0) for f in p['factors'].values())}+ per factor, seeds "
                          f"{p.get('truth_seeds')}" for n, p in s["policies"].items())
    L += [f"Factors: {', '.join(cfg['factors'])}. Truth (matched seeds under every condition, Wilson 95% "
          f"intervals): {truth_txt}. Edits: {cfg['predict']['n_edit']} "
          f"observations of S_val per factor, {cfg['predict']['n_candidates']} candidates each, editor "
          f"`{cfg['predict']['editor']}`, critic `{cfg['predict']['critic']}`. Score `{cfg['predict']['score']}`, "
          f"threshold `{cfg['predict']['threshold']}` (eq. 4) with R_nom = the nominal success measured in the cell.",
          ""]
    pols = s["policies"]
    if any("spearman" in p for p in pols.values()):
        L += ["## Table 2 analog: predictions from edited observations", "",
              "| | " + " | ".join(pols) + " |", "|---|" + "---|" * len(pols)]
        L.append("| Spearman rho (higher is better) | " + " | ".join(_fmt(p.get("spearman")) for p in pols.values()) + " |")
        L.append("| mean abs prediction error (lower is better) | "
                 + " | ".join(_fmt(p.get("mean_abs_error")) for p in pols.values()) + " |")
        L.append("| paper: rho / error | " + " | ".join(
            f"{_fmt((p.get('paper') or {}).get('spearman'))} / {_fmt((p.get('paper') or {}).get('mean_abs_error'))}"
            for p in pols.values()) + " |")
        L.append("| error of trivial predictors: R_nom / 0 for every factor | " + " | ".join(
            f"{_fmt(((p.get('baselines') or {}).get('predict_r_nom') or {}).get('mean_abs_error'))} / "
            f"{_fmt(((p.get('baselines') or {}).get('predict_zero') or {}).get('mean_abs_error'))}"
            for p in pols.values()) + " |")
        L.append("| nominal success R_nom (trials) | " + " | ".join(
            f"{_fmt(p['nominal']['success_rate'])} ({p['nominal']['trials']})" for p in pols.values()) + " |")
        L.append("| detector: k, abs(S_nom), tau | " + " | ".join(
            f"{(p.get('detector') or {}).get('k')}, {(p.get('detector') or {}).get('n_nom')}, "
            f"{_fmt((p.get('detector') or {}).get('tau'), 4)}" for p in pols.values()) + " |")
        L.append("")
    if any("real_frames" in p for p in pols.values()):
        L += ["## Table 3 analog: the same detector on real first frames (section 5.3)", "",
              "| | " + " | ".join(pols) + " |", "|---|" + "---|" * len(pols)]
        L.append("| Spearman rho | " + " | ".join(_fmt((p.get("real_frames") or {}).get("spearman")) for p in pols.values()) + " |")
        L.append("| mean abs prediction error | " + " | ".join(
            _fmt((p.get("real_frames") or {}).get("mean_abs_error")) for p in pols.values()) + " |")
        L.append("| paper: rho / error | " + " | ".join(
            f"{_fmt((p.get('paper') or {}).get('real_spearman'))} / {_fmt((p.get('paper') or {}).get('real_mean_abs_error'))}"
            for p in pols.values()) + " |")
        L.append("| truth seeds whose scene is also in S_nom | " + " | ".join(
            str((p.get("real_frames") or {}).get("seed_overlap_with_s_nom")) for p in pols.values()) + " |")
        L.append("| real nominal frames: predicted / true success | " + " | ".join(
            f"{_fmt(((p.get('real_frames') or {}).get('nominal') or {}).get('predicted_success'))} / "
            f"{_fmt(((p.get('real_frames') or {}).get('nominal') or {}).get('true_success'))}" for p in pols.values()) + " |")
        L.append("")
    for name, p in pols.items():
        L += [f"## {name}: per factor", ""]
        if f"{name}_pipeline" in s.get("figures", {}):
            L += [f"![{name} pipeline]({s['figures'][name + '_pipeline']})", ""]
        if f"{name}_real" in s.get("figures", {}):
            L += [f"![{name} real frames]({s['figures'][name + '_real']})", ""]
        L += ["| factor | true success [95% CI] (trials) | predicted (edits) [95% CI] | kept / discarded edits | "
              "predicted (real frames) |", "|---|---|---|---|---|"]
        for f, r in sorted(p["factors"].items(), key=lambda kv: (kv[1].get("true_success") or 0, kv[0])):
            L.append(f"| {f} | {_fmt(r.get('true_success'))} [{_fmt(r.get('true_ci_low'))}, {_fmt(r.get('true_ci_high'))}]"
                     f" ({r.get('trials')}) | {_fmt(r.get('predicted_success'))} [{_fmt(r.get('pred_ci_low'))}, "
                     f"{_fmt(r.get('pred_ci_high'))}] | {r.get('n_edited', 'n/a')} / {r.get('n_discarded', 'n/a')} | "
                     f"{_fmt(r.get('real_frames_predicted_success'))} |")
        L.append("")
        notes = (p.get("detector") or {}).get("detector_notes")
        if notes:
            L += ["Detector notes: " + "; ".join(notes), ""]
        diag = p.get("diagnostics")
        if diag:
            m = diag["mean"]
            L += [f"### {name}: why the numbers are what they are (edit realism, anomaly-to-failure gap)", "",
                  f"Mean over factors (kNN k = {diag['k_realism']}, cosine, policy embedding): edited->real "
                  f"{_fmt(m['edited_to_real'], 4)}, nominal->real {_fmt(m['nominal_to_real'], 4)}, real->real "
                  f"{_fmt(m['real_to_real'], 4)}; realism ratio (edited->real / nominal->real; 1 = edits no closer "
                  f"to the real factor than unedited nominal frames, floor = {_fmt(m['floor_ratio'])}) = "
                  f"{_fmt(m['realism_ratio'])}. Mean anomaly gap (edited - real anomaly rate) = "
                  f"{_fmt(m['anomaly_gap'])} (mean abs {_fmt(diag.get('mean_abs_anomaly_gap'))}); mean |error| of the "
                  f"detector on real frames (anomaly-to-failure gap) = {_fmt(m['detector_error'])}, of the edits = "
                  f"{_fmt(m['edit_error'])}.", "",
                  "| factor | edited->real | nominal->real | real->real | realism ratio | anomaly rate edited | "
                  "anomaly rate real | true failure rate |", "|---|---|---|---|---|---|---|---|"]
            for f, r in diag["factors"].items():
                tf = p["factors"][f].get("true_success")
                L.append(f"| {f} | {_fmt(r['edited_to_real'], 4)} | {_fmt(r['nominal_to_real'], 4)} | "
                         f"{_fmt(r['real_to_real'], 4)} | {_fmt(r['realism_ratio'])} | {_fmt(r['anomaly_rate_edited'])} | "
                         f"{_fmt(r['anomaly_rate_real'])} | {_fmt(None if tf is None else 1 - tf)} |")
            L.append("")
    ab = results.get("ablation") or {}
    if ab:
        L += ["## Appendix D analog: ablation over k and |S_nom|", ""]
        for name, a in ab.items():
            L += [f"### {name} (nominal set: {a['n_nominal_set']} observations)", "", "Edited observations:", "",
                  "```", a["edited_table"] or "(no grid)", "```", ""]
            if a.get("real_table"):
                L += ["Real first frames:", "", "```", a["real_table"], "```", ""]
            if a.get("variants"):
                L += ["Other scores and thresholds at the default detector:", "",
                      "| score | threshold | R_nom | source | k | abs(S_nom) | rho | error |",
                      "|---|---|---|---|---|---|---|---|"]
                for v in a["variants"]:
                    L.append(f"| {v['score']} | {v['threshold']} | {_fmt(v.get('r_nom'))} | {v['source']} | {v['k']} | "
                             f"{v['n_nom']} | "
                             f"{_fmt(v.get('spearman'))} | {_fmt(v.get('mean_abs_error'))} |"
                             + (f" skipped: {v['skipped']}" if v.get("skipped") else ""))
                L.append("")
    tg = results.get("targeted")
    if tg:
        L += ["## Section 5.2 analog: targeted data collection", "",
              f"Policy `{tg['policy']}`; the factors predicted worst: {', '.join(tg['worst_predicted'])}. "
              f"Demonstrations per factor: " + ", ".join(f"{f} {d.get('episodes')} ({d.get('successes')} successful)"
                                                       for f, d in tg["demos"].items())
              + f". Original data: {tg['original_data']}. Co-fine-tuning: {tg['finetune']['steps']} steps, batch "
              f"{tg['finetune']['batch_size']} ({round((1 - tg['finetune']['mix']) * 100)}% original / "
              f"{round(tg['finetune']['mix'] * 100)}% new), lr {tg['finetune']['lr']} with {tg['finetune']['warmup']} "
              f"warm-up steps; loss {_fmt(tg['finetune']['first_loss'], 3)} -> {_fmt(tg['finetune']['last_loss'], 3)}.", ""]
        L += [f"'before' = {tg.get('before_source', 'truth (step 1)')}.", ""]
        if "targeted" in s.get("figures", {}):
            L += [f"![targeted]({s['figures']['targeted']})", ""]
        L += ["| condition | kind | before | after [95% CI] | trials | improvement factor |", "|---|---|---|---|---|---|"]
        for c, r in tg["conditions"].items():
            L.append(f"| {c} | {r['kind']} | {_fmt(r['before'])} | {_fmt(r['after'])} [{_fmt(r['after_ci_low'])}, "
                     f"{_fmt(r['after_ci_high'])}] | {r['trials']} | {_fmt(r['improvement_factor'])} |")
        L.append("")
        for kind, r in (tg.get("by_kind") or {}).items():
            L.append(f"- {kind} ({r['n_conditions']} condition(s)): mean success {_fmt(r['mean_before'])} -> "
                     f"{_fmt(r['mean_after'])}, improvement factor {_fmt(r['improvement_factor'])}")
        L.append("")
    return "\n".join(L) + "\n"
