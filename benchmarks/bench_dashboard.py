"""Dashboard latency: R_nom slider -> recomputed predictions, and first paint of the sample.

1. Slider: ``DashboardModel.set_r_nom`` (tau from eq. 4, flags, predictions with Wilson
   intervals, ranking, Spearman rho and mean abs error against a truth file) for 12 factors x
   100 edited observations, n_val = 200, |S_nom| = 3000, D = 512. Target < 50 ms. Named peer:
   recomputing the kNN scores of every edited and validation observation (what a dashboard that
   did not keep scores would do per move), with the project's own KNNScorer.
2. First paint: ``roboart dashboard`` in a subprocess on the bundled sample (a fresh run
   directory = cold, then the same one again = warm), Debian's Chromium headless via Playwright;
   time from process start until the Threshold panel's text is on the page. Target < 5 s.
   Without sample_data/ it measures the same on a synthetic 12-factor run and says so.
3. All factors shown: on the same starts, the time from process start until the page's header
   says every factor of both policies is scored ("hybrid: 12 of 12 factors scored · diffusion: 12
   of 12 factors scored"). Target < 10 s on a fresh checkout's state (an empty sample-run
   directory): the bundled snapshot (``sample_data/sample_run/``) seeds it.

4. With ``--first-review``, on the cold start also the time until the first edited observation is
   under review (the background fill's first factor: edits, critic verdicts, and the embedding of
   S_nom and S_val by both policies).

5. With ``--clients N``: many reviewers at once. The dashboard serves the 12-factor run in a
   subprocess; N websocket clients (viser's own protocol, as its page speaks it) move the R_nom
   slider and review (Accept / Reject, 1 interaction in 5) with 0.2-1 s between interactions, for
   ``--seconds`` each. An interaction's latency: from sending it until the client receives the
   page update that shows it: the Threshold summary with its R_nom, or with a value another
   client sent later (a newer state that superseded it), for a slider move; the workbench (the
   review view) saying "reviewed X of Y" with X past what the client last saw, for a decision. A 1-client run in the
   same invocation is the baseline. Prints one JSON line per run (median / p90 / max in seconds,
   the machine's load average beside them). Target with 12 clients: median <= 0.3 s, p90 <= 1 s.

    python benchmarks/bench_dashboard.py [--repeats 50] [--skip-paint] [--first-review]
    python benchmarks/bench_dashboard.py --clients 12 [--seconds 30]
"""
from __future__ import annotations

import argparse
import os
import shutil
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests" / "dashboard"))


def build_store(root: Path, n_factors=12, n_obs=100, n_val=200, n_nom=3000, d=512, seed=0):
    """A run store with the pipeline's records for 2 policies (written through the RunStore API)."""
    import json

    from dash_synthetic import CAMERAS, add_factor_edits
    from roboart.core.factors import PAPER_FACTORS
    from roboart.core.runstore import RunStore
    from roboart.core.scoring import KNNScorer

    rng = np.random.default_rng(seed)
    store = RunStore.open(root)
    names = list(PAPER_FACTORS[:n_factors])
    truth = {"nominal": {"success_rate": 0.65, "trials": 100},
             "factors": {n: {"success_rate": float(rng.uniform(0.1, 0.7)), "trials": 50} for n in names}}
    (root / "truth.json").write_text(json.dumps(truth))
    store.save_config({"observations": {"nominal": str(root), "val": str(root)},  # the shape of RunConfig.to_json()
                       "policies": [{"name": "hybrid", "embedder": "x", "params": {}, "r_nom": None}],
                       "scoring": {"score": "knn-cosine", "k": 5, "n_nom": None, "r_nom": 0.65,
                                   "threshold": "conformal", "seed": 0}, "truth": {"hybrid": "truth.json"}})
    img = {c: store.put_image(rng.integers(0, 255, (16, 16, 3), dtype=np.uint8)) for c in CAMERAS}
    for set_name, n in (("nominal", n_nom), ("val", n_val), ("edit", n_obs)):
        store.record_observations(set_name, root, [(f"{set_name}_{i:04d}", i, img, f"{set_name}{i}") for i in range(n)])
    center = rng.normal(size=d)
    nominal = (center + rng.normal(size=(n_nom, d))).astype(np.float32)
    ids = store.observation_ids("nominal")
    store.save_embeddings("nom", "hybrid", {}, "nominal", ids, ids, [nominal])
    scorer = KNNScorer(k=5).fit(nominal)
    val = (center + rng.normal(size=(n_val, d))).astype(np.float32)
    vids = store.observation_ids("val")
    store.save_embeddings("val", "hybrid", {}, "val", vids, vids, [val])
    store.save_scores("sval", "hybrid", "val", "val", "nom", "knn-cosine", 5, None, 0, vids, scorer.score(val))
    edit_ids = store.observation_ids("edit")
    queries = [val]
    for j, name in enumerate(names):
        _f, kept = add_factor_edits(store, rng, name, "lighting", edit_ids, rejected_every=10**9)
        emb = (center + (1 + 0.1 * j) * rng.normal(size=(len(kept), d))).astype(np.float32)
        store.save_embeddings(f"e{j}", "hybrid", {}, name, kept, kept, [emb])
        store.save_scores(f"s{j}", "hybrid", name, f"e{j}", "nom", "knn-cosine", 5, None, 0, kept, scorer.score(emb))
        queries.append(emb)
    store.add_threshold("hybrid", 0.65, 5, None, "knn-cosine", 0.0, n_val=n_val)
    return store, nominal, np.concatenate(queries)


def bench_slider(repeats: int) -> dict:
    from roboart.core.scoring import KNNScorer
    from roboart.dashboard.model import DashboardModel

    tmp = Path(tempfile.mkdtemp(prefix="roboart-bench-"))
    try:
        store, nominal, queries = build_store(tmp / "run")
        model = DashboardModel(store, audit=False)
        th = model.threshold
        assert len(th.data.factors) == 12 and all(len(f.scores) == 100 for f in th.data.factors.values())
        values = np.round(np.linspace(0.30, 0.95, repeats), 4)
        times = []
        for v in values:
            t = time.perf_counter()
            model.set_r_nom(float(v))
            times.append(time.perf_counter() - t)
        assert th.metrics is not None  # truth was evaluated on every move
        model.dirty.take()
        # and the panel update that follows (table and numbers into viser; figures come later)
        from roboart.dashboard.app import DashboardApp

        app = DashboardApp(model, port=_free_port())
        render = []
        for v in values[: max(5, len(values) // 5)]:
            model.set_r_nom(float(v) / 2 + 0.2)
            t = time.perf_counter()
            app.render(model.dirty.take())
            render.append(time.perf_counter() - t)
        app.server.stop()
        t = time.perf_counter()
        KNNScorer(k=5).fit(nominal).score(queries)
        peer = time.perf_counter() - t
        store.close()
        return {"median_ms": 1e3 * float(np.median(times)), "p95_ms": 1e3 * float(np.percentile(times, 95)),
                "max_ms": 1e3 * float(np.max(times)), "peer_ms": 1e3 * peer, "n": len(times),
                "render_ms": 1e3 * float(np.median(render))}
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


PEER = ("import time, viser; s = viser.ViserServer(host='127.0.0.1', port={port}); "
        "s.gui.add_markdown('roboart: quantile level'); time.sleep(600)")


ALL_SCORED = "text=/hybrid: 12 of 12 factors scored . diffusion: 12 of 12 factors scored/"


def first_paint(run_dir: Path | None, env: dict, label: str, timeout: float = 60.0, peer: bool = False,
                all_factors: bool = False, first_review: bool = False) -> dict:
    """Seconds from `roboart dashboard` start until the Threshold panel's text shows in Chromium
    (and, with ``all_factors``, until the header says all 12 factors of both policies are scored).

    ``peer=True`` measures the same for viser's minimal page (one markdown element): the floor.
    """
    from playwright.sync_api import sync_playwright

    port = _free_port()
    cmd = [sys.executable, "-m", "roboart.cli", "dashboard", "--port", str(port)]
    if run_dir is not None:
        cmd.insert(4, str(run_dir))
    if peer:
        cmd = [sys.executable, "-c", PEER.format(port=port)]
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path="/usr/bin/chromium",
                                    args=["--headless", "--no-sandbox", "--disable-gpu",
                                          "--disable-background-networking"])
        page = browser.new_page()
        t0 = time.perf_counter()
        proc = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        try:
            url = f"http://127.0.0.1:{port}"
            while time.perf_counter() - t0 < timeout:
                try:
                    page.goto(url, timeout=2000)
                    break
                except Exception:
                    time.sleep(0.05)
            served = time.perf_counter() - t0
            page.get_by_text("roboart").first.wait_for(timeout=timeout * 1000)
            page.locator("text=/quantile level|No scored policy/").first.wait_for(timeout=timeout * 1000)
            painted = time.perf_counter() - t0
            numbers = page.get_by_text("quantile level").count() > 0
            everything, metrics = None, {}
            if all_factors:
                try:
                    page.locator(ALL_SCORED).first.wait_for(timeout=timeout * 1000)
                    everything = time.perf_counter() - t0
                except Exception:  # not within the timeout: reported as such
                    everything = None
                else:
                    metrics = _shown_metrics(page)
            review = None
            if first_review:
                try:
                    page.locator("text=/1 of [0-9]+ in this queue/").first.wait_for(timeout=600_000)
                    review = time.perf_counter() - t0
                except Exception:
                    review = None
        finally:
            proc.terminate()
            try:
                proc.wait(10)
            except subprocess.TimeoutExpired:  # a background fill stops at its next step: not waited for
                proc.kill()
                proc.wait(10)
            browser.close()
    return {"label": label, "served_s": served, "paint_s": painted, "with_numbers": numbers, "all_s": everything,
            "all_asked": all_factors, "timeout_s": timeout, "metrics": metrics, "review_s": review,
            "review_asked": first_review}


def _shown_metrics(page) -> dict:
    """Spearman rho and mean abs error per policy as the Policies tab shows them side by side."""
    import re

    page.get_by_role("tab", name="Policies").click()
    page.get_by_text("Compare side by side").first.click()
    out = {}
    for policy in ("hybrid", "diffusion"):
        el = page.locator(f"text=/{policy}: R_nom .* error [0-9.]+/").first
        el.wait_for(timeout=20_000)
        m = re.search(rf"{policy}: R_nom ([0-9.]+).*?ρ ([0-9.]+|n/a), error ([0-9.]+)", el.inner_text())
        if m:
            out[policy] = {"r_nom": m.group(1), "rho": m.group(2), "error": m.group(3)}
    return out


def bench_paint(first_review: bool = False) -> list[dict]:
    from roboart.cli.commands.dashboard import sample_data_dir

    results = []
    tmp = Path(tempfile.mkdtemp(prefix="roboart-bench-paint-"))
    try:
        env = dict(os.environ, ROBOART_SAMPLE_RUN=str(tmp / "sample-run"))
        results.append(first_paint(None, env, "peer: viser's minimal page", peer=True))
        if (sample_data_dir() / "observations" / "nominal").is_dir():
            results.append(first_paint(None, env, "sample, cold run directory (fresh checkout)", all_factors=True,
                                       first_review=first_review))
            time.sleep(1)
            results.append(first_paint(None, env, "sample, warm run directory", all_factors=True))
        else:
            store, _n, _q = build_store(tmp / "synthetic")
            store.close()
            results.append(first_paint(tmp / "synthetic", env, "synthetic 12x100 run (no sample_data/)"))
        return results
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


# --- many reviewers at once ----------------------------------------------------------------------
SERVE = """
import json, sys, time
sys.path.insert(0, {tests!r})
from pathlib import Path
from roboart.core.runstore import RunStore
from roboart.dashboard.app import DashboardApp
from roboart.dashboard.model import DashboardModel
model = DashboardModel(RunStore.open(Path({run!r})), audit=False)
app = DashboardApp(model, host="127.0.0.1", port={port}).start()
p = app.panels
uuid = lambda h: getattr(h, "handle", h)._impl.uuid  # a SafeElement's viser handle (or an older checkout's own)
ids = {{"slider": uuid(p["threshold"].gui_r_nom), "summary": uuid(p["threshold"].gui_summary)}}
if hasattr(p["workbench"], "gui_actions"):  # an older checkout: one shared workbench, a "Decide" group
    ids.update(decide=uuid(p["workbench"].gui_actions), progress=uuid(p["workbench"].gui_view))
print(json.dumps(ids), flush=True)  # else each tab's own workbench: its client finds its elements
app.wait()
"""


def _decode(frame: bytes) -> list[dict]:
    """viser's wire format: sizes, zstd-compressed msgpack of {"messages": [...]}, binary buffers."""
    import msgspec
    import zstandard

    n = int.from_bytes(frame[:8], "little")
    c = int.from_bytes(frame[8:16], "little")
    inner = zstandard.ZstdDecompressor().decompress(frame[16:16 + c], max_output_size=n)
    return msgspec.msgpack.decode(inner).get("messages", [])


async def _client(i: int, url: str, ids: dict, until: float, sent: dict, out: list, seed: int) -> None:
    import asyncio
    import random
    import re

    import msgspec
    import viser
    from websockets.asyncio.client import connect

    rng = random.Random(seed)
    r_nom_re = re.compile(r"R_nom = \*\*([0-9.]+)\*\*")
    done_re = re.compile(r"reviewed ([0-9]+) of")  # the workbench's head: what the reviewer looks at
    state = {"r_nom": None, "reviewed": -1}
    own: dict = {}  # this client's own workbench elements (label -> uuid), as its page learns them
    pending: dict = {}
    arrived = asyncio.Event()
    async with connect(url, subprotocols=[f"viser-v{viser.__version__}"], max_size=None, compression=None,
                       open_timeout=60) as ws:
        await ws.send(msgspec.msgpack.encode({
            "type": "ViewerCameraMessage", "wxyz": [1, 0, 0, 0], "position": [0, 0, 3], "fov": 1.0, "near": 0.01,
            "far": 100.0, "image_height": 600, "image_width": 800, "look_at": [0, 0, 0], "up_direction": [0, 0, 1]}))

        async def receive() -> None:
            async for frame in ws:
                if not isinstance(frame, bytes):
                    continue
                now = time.perf_counter()
                for m in _decode(frame):
                    content = None  # a Markdown element's text travels as "_markdown"
                    props = m.get("props") if isinstance(m.get("props"), dict) else {}
                    # this tab's own workbench (one per browser tab): its buttons and view, by label
                    if m.get("type") == "GuiButtonMessage" and props.get("label") in ("Accept", "Reject"):
                        own[props["label"]] = m.get("uuid")
                    elif m.get("type") == "GuiButtonGroupMessage" and props.get("label") in ("Move", "Replace?"):
                        own[props["label"]] = m.get("uuid")
                    if m.get("type") == "GuiUpdateMessage":
                        u = m.get("updates") or {}
                        content, uuid = u.get("_markdown", u.get("content")), m.get("uuid")
                    elif m.get("type") in ("GuiMarkdownMessage", "GuiHtmlMessage") and props:
                        content, uuid = props.get("_markdown", props.get("content")), m.get("uuid")
                        if m["type"] == "GuiHtmlMessage" and "rbw-head" in (content or "") and "progress" not in ids:
                            own["progress"] = uuid
                    if content is None:
                        continue
                    if uuid == ids["summary"] and (g := r_nom_re.search(content)):
                        state["r_nom"] = v = round(float(g.group(1)), 2)
                        p = pending.get("slider")
                        if p and (v == p[1] or any(t >= p[0] for t in sent.get(v, ()))):
                            out.append(("slider", now - p[0]))
                            pending.pop("slider")
                            arrived.set()
                    elif uuid == ids.get("progress", own.get("progress")) and (g := done_re.search(content)):
                        state["reviewed"] = n = int(g.group(1))
                        p = pending.get("review")
                        if p and n > p[1]:
                            out.append(("review", now - p[0]))
                            pending.pop("review")
                            arrived.set()

        task = asyncio.create_task(receive())
        await asyncio.sleep(1.0 + 0.1 * i)  # the initial state arrives first

        async def click(uuid: str, value: Any) -> None:
            await ws.send(msgspec.msgpack.encode({"type": "GuiUpdateMessage", "uuid": uuid, "updates": {"value": value}}))

        if "decide" not in ids and "Move" in own:  # each reviewer starts further down the queue
            for _ in range(25 * i):
                await click(own["Move"], "Skip ▶")
        while time.perf_counter() < until:
            arrived.clear()
            if rng.random() < 0.2 and state["reviewed"] >= 0:
                t0 = time.perf_counter()
                pending["review"] = (t0, state["reviewed"])
                choice = rng.choice(["Accept", "Reject"])
                if "decide" in ids:
                    await click(ids["decide"], choice)
                elif choice in own:
                    await click(own[choice], True)
                    if "Replace?" in own:  # the item had a decision already: replace it, as a reviewer would
                        await click(own["Replace?"], "Replace it")
                kind = "review"
            else:
                v = round(rng.choice([x for x in range(5, 96) if x / 100 != state["r_nom"]]) / 100, 2)
                t0 = time.perf_counter()
                sent.setdefault(v, []).append(t0)
                pending["slider"] = (t0, v)
                await ws.send(msgspec.msgpack.encode({"type": "GuiUpdateMessage", "uuid": ids["slider"],
                                                      "updates": {"value": v}}))
                kind = "slider"
            try:
                await asyncio.wait_for(arrived.wait(), timeout=max(0.1, min(30.0, until + 30 - time.perf_counter())))
            except asyncio.TimeoutError:
                if pending.pop(kind, None) is not None:
                    out.append((kind, 30.0))  # counted at the timeout: no update showed it
            await asyncio.sleep(rng.uniform(0.2, 1.0))
        task.cancel()


def bench_clients(n_clients: int, seconds: float, run_dir: Path) -> dict:
    import asyncio
    import json

    port = _free_port()
    code = SERVE.format(tests=str(ROOT / "tests" / "dashboard"), run=str(run_dir), port=port)
    log = open(os.environ.get("ROBOART_BENCH_SERVER_LOG", str(run_dir.parent / f"server-{n_clients}.log")), "w")
    cmd = [sys.executable, "-c", code]
    if os.environ.get("ROBOART_BENCH_SERVER"):  # a profiling server script: SCRIPT RUN_DIR PORT
        cmd = [sys.executable, os.environ["ROBOART_BENCH_SERVER"], str(run_dir), str(port)]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=log, text=True)
    try:
        line = ""
        while not line.startswith('{"slider"'):  # viser prints its banner first
            line = proc.stdout.readline()
            if not line and proc.poll() is not None:
                raise RuntimeError("the dashboard server did not start")
        ids = json.loads(line)
        out: list = []
        sent: dict = {}

        async def go() -> None:
            until = time.perf_counter() + seconds
            await asyncio.gather(*(_client(i, f"ws://127.0.0.1:{port}", ids, until, sent, out, seed=i)
                                   for i in range(n_clients)))

        load_before = os.getloadavg()
        asyncio.run(go())
        lat = np.array([t for _k, t in out]) if out else np.array([np.nan])
        by_kind = {k: int(sum(1 for kk, _ in out if kk == k)) for k in ("slider", "review")}
        return {"clients": n_clients, "seconds": seconds, "interactions": len(out), "by_kind": by_kind,
                "median_s": round(float(np.median(lat)), 4), "p90_s": round(float(np.percentile(lat, 90)), 4),
                "max_s": round(float(np.max(lat)), 4), "timeouts": int(sum(1 for _k, t in out if t >= 30.0)),
                "load_avg_before": [round(x, 2) for x in load_before],
                "load_avg_after": [round(x, 2) for x in os.getloadavg()], "cpus": os.cpu_count()}
    finally:
        proc.terminate()
        try:
            proc.wait(10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(10)
        log.close()


def main_clients(n_clients: int, seconds: float) -> None:
    import json

    tmp = Path(tempfile.mkdtemp(prefix="roboart-bench-clients-"))
    try:
        store, _n, _q = build_store(tmp / "run")
        store.close()
        for n in (1, n_clients) if n_clients != 1 else (1,):
            r = bench_clients(n, seconds, tmp / "run")
            r["uptime"] = subprocess.run(["uptime"], capture_output=True, text=True).stdout.strip()
            print(json.dumps(r), flush=True)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=50)
    ap.add_argument("--skip-paint", action="store_true")
    ap.add_argument("--first-review", action="store_true",
                    help="also time the cold start until the first edited observation is under review (minutes)")
    ap.add_argument("--clients", type=int, default=0,
                    help="many reviewers at once: N websocket clients (and a 1-client baseline); nothing else runs")
    ap.add_argument("--seconds", type=float, default=30.0, help="how long each --clients run lasts (default 30)")
    args = ap.parse_args()
    if args.clients:
        main_clients(args.clients, args.seconds)
        return
    r = bench_slider(args.repeats)
    print("slider -> predictions (12 factors x 100 obs, n_val 200, |S_nom| 3000, D 512, with truth metrics)")
    print(f"  DashboardModel.set_r_nom: median {r['median_ms']:.2f} ms, p95 {r['p95_ms']:.2f} ms, "
          f"max {r['max_ms']:.2f} ms over {r['n']} moves")
    print(f"  target 50 ms: median is {50 / r['median_ms']:.0f}x under it")
    print(f"  then the fast panel update (tables, numbers, review; figures follow when the slider rests): "
          f"median {r['render_ms']:.1f} ms")
    print(f"  peer, re-scoring all 1400 embeddings with KNNScorer: {r['peer_ms']:.1f} ms "
          f"-> keeping scores is {r['peer_ms'] / r['median_ms']:.0f}x faster")
    if args.skip_paint:
        return
    if not Path("/usr/bin/chromium").exists():
        print("first paint: skipped (needs /usr/bin/chromium)")
        return
    results = bench_paint(args.first_review)
    floor = results[0]["paint_s"]
    for p in results:
        print(f"first paint, {p['label']}: page served {p['served_s']:.2f} s, painted {p['paint_s']:.2f} s "
              f"({'with predictions' if p['with_numbers'] else 'run still filling in'}); "
              f"target 5 s: {5 / p['paint_s']:.2f}x; vs viser's minimal page: {p['paint_s'] / floor:.2f}x")
        if p.get("all_asked"):
            print(f"  all 12 factors x 2 policies shown: " + (f"{p['all_s']:.2f} s (target 10 s)" if p["all_s"]
                  else f"not within {p['timeout_s']:.0f} s"))
            if p.get("review_asked"):
                print("  first edited observation under review: " + (f"{p['review_s']:.1f} s" if p["review_s"]
                      else "not within 600 s"))
            for policy, v in p.get("metrics", {}).items():
                print(f"  the page shows {policy}: R_nom {v['r_nom']}, Spearman rho {v['rho']}, "
                      f"mean abs error {v['error']}")
    print(f"(machine load average now: {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores)")


if __name__ == "__main__":
    main()
