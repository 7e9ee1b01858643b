"""``factor_cells`` (a factor's cells read in four queries, what the audit recording reads) gives what
the per-cell reads give: ``candidates``, ``critic_decision`` and ``effective_decision`` of every cell,
with overrides in effect, undone, and made on candidates that are no longer the latest."""
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "dashboard"))
from dash_synthetic import make_synthetic_run  # noqa: E402

import numpy as np  # noqa: E402
from roboart.core.critics.base import Decision  # noqa: E402


def test_factor_cells_are_the_per_cell_reads(tmp_path):
    store = make_synthetic_run(tmp_path / "run", n_nom=12, n_val=12, n_edit=6)
    obs = store.observation_ids("edit")
    store.set_override(obs[1], "laptop", "wrist", True, 2, "kept by hand")
    store.set_override(obs[2], "laptop", "overhead", False, None, "none of these")
    store.set_override(obs[3], "mat_blue", "wrist", False, None, "")
    store.set_override(obs[3], "mat_blue", "wrist", True, 1, "on second thought")
    store.set_override(obs[4], "light_red", "overhead", True, 0, "undone later")
    store.undo_override(obs[4], "light_red", "overhead")
    store.set_override(obs[5], "laptop", "overhead", True, 1, "made on the first edit")
    rng = np.random.default_rng(7)
    for o in obs[4:]:  # newer candidates (another edit key), judged twice: the latest verdict wins
        orig = store.observation("edit", o)["images"]["overhead"]
        key = f"re-edit-{o}"
        store.save_edit(key, o, "laptop", "overhead", orig, "again", {"name": "fake"}, 4, 1,
                        [(rng.integers(0, 255, (16, 16, 3), dtype=np.uint8), {"j": j}) for j in range(4)])
        for n, dec in enumerate([Decision(False, None, "first look"), Decision(True, 3, "second look")]):
            store.save_decision(f"{key}-critic-{n}", key, o, "laptop", "overhead", dec, {"name": "fake"})
    cells = 0
    for f in store.factors():
        found = store.factor_cells(f.name)
        for o in obs:
            for cam in ("overhead", "wrist"):
                want = (store.candidates(o, f.name, cam), store.critic_decision(o, f.name, cam),
                        store.effective_decision(o, f.name, cam))
                if not want[0]:
                    assert (o, cam) not in found
                    continue
                assert found[(o, cam)] == want
                cells += 1
    assert cells == 3 * 6 * 2
    store.close()
