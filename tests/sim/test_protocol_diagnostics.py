"""The protocol's diagnostics: the Mahalanobis diagnosis (sim/experiment/mahalanobis_check.py: the
principal and residual parts add up to the whitened distance, the residual is the PCA
reconstruction error, a shift outside the nominal subspace shows in the residual only) and the
edit-count intervals (sim/experiment/edit_counts.py: fewer edits, wider intervals)."""
from __future__ import annotations

import numpy as np

from roboart.sim.experiment import edit_counts
from roboart.sim.experiment.mahalanobis_check import Spectrum, main


def _nominal(seed=0, n=400, d=12, rank=3):
    rng = np.random.default_rng(seed)
    basis = np.linalg.qr(np.random.default_rng(99).normal(size=(d, d)))[0]  # one subspace for every draw
    scales = np.r_[np.full(rank, 5.0), np.full(d - rank, 0.05)]
    return rng.normal(size=(n, d)) * scales @ basis.T + 1.0, basis


def test_parts_add_up_and_the_residual_is_the_reconstruction_error():
    X, _ = _nominal()
    sp = Spectrum(X)
    Z = np.random.default_rng(1).normal(size=(7, X.shape[1]))
    from sklearn.covariance import LedoitWolf

    full = LedoitWolf().fit(X).mahalanobis(Z)  # the product's score (core/mahalanobis.py equals it)
    np.testing.assert_allclose(sp.principal(Z, 3) + sp.residual_whitened(Z, 3), full, rtol=1e-6)
    wide = np.random.default_rng(3).normal(size=(20, 40))  # D > N: the off-span directions count too
    np.testing.assert_allclose(Spectrum(wide).principal(Z[:, :1].repeat(40, 1), 5)
                               + Spectrum(wide).residual_whitened(Z[:, :1].repeat(40, 1), 5),
                               LedoitWolf().fit(wide).mahalanobis(Z[:, :1].repeat(40, 1)), rtol=1e-6)
    V = sp.components_[:3]
    recon = (Z - sp.mean_) @ V.T @ V + sp.mean_
    np.testing.assert_allclose(sp.residual(Z, 3), ((Z - recon) ** 2).sum(1), rtol=1e-9, atol=1e-12)
    assert sp.explained(3) > 0.99 and sp.explained(X.shape[1]) == 1.0


def test_a_shift_off_the_nominal_subspace_moves_the_residual_not_the_principal_part():
    X, basis = _nominal()
    sp = Spectrum(X)
    val = _nominal(seed=2)[0]  # a fresh draw of the same distribution
    off = val + 0.5 * basis[:, -1]  # along a low-variance direction: small in pixels, huge whitened
    ratio = lambda f: np.median(f(off, 3)) / np.median(f(val, 3))  # noqa: E731
    assert ratio(sp.residual_whitened) > 10 and 0.5 < ratio(sp.principal) < 2


def test_a_bad_set_is_one_line(tmp_path, capsys):
    assert main(["--set", "dev", "--out", str(tmp_path / "o.json")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("error: --set expects NAME=OUT:WORK") and "\n" not in err


def _set(seed=0):
    """A synthetic experiment set: S_nom, S_val and six factors whose edits drift further each."""
    rng = np.random.default_rng(seed)
    centre = rng.normal(size=16)
    nominal = centre + 0.1 * rng.normal(size=(300, 16))
    emb = {"nominal": nominal, "val": centre + 0.1 * rng.normal(size=(120, 16))}
    truth = {}
    for i in range(6):
        f = f"f{i}"
        emb[f] = centre + 0.1 * rng.normal(size=(100, 16)) + 0.03 * i * rng.normal(size=(100, 16))
        truth[f] = {"success_rate": 0.8 - 0.12 * i, "trials": 50}
    return {"emb": emb, "truth": {"factors": truth}, "r_nom": 0.8, "factors": list(truth)}


def test_fewer_edits_give_wider_intervals_and_episodes_do_not_depend_on_them():
    res = edit_counts.intervals(_set(), "hybrid", (10, 100), n_boot=200)
    few, many = res["rows"]
    assert few["edits"]["mean_abs_error_width"] > many["edits"]["mean_abs_error_width"]
    assert few["edits_per_factor"] == 10 and res["setting"] == ["binary", 5, 1000]
    for row in res["rows"]:
        assert row["both"]["mean_abs_error_width"] >= 0.5 * row["episodes"]["mean_abs_error_width"]
        lo, hi = row["episodes"]["spearman_ci"]
        assert -1 <= lo <= hi <= 1
    assert edit_counts.intervals(_set(), "hybrid", (10, 100), n_boot=200) == res  # seeded


def test_token_groups_follow_the_policy_layout(tmp_path):
    from roboart.sim.experiment.protocol import choose, token_groups

    d = tmp_path / "dfn"
    d.mkdir()
    d.joinpath("config.json").write_text('{"config": {"arch": "diffusion", "d_model": 4, "tokens_per_camera": 2, '
                                         '"cameras": ["overhead", "wrist"]}}')
    g = token_groups(d)
    assert g["all"] == slice(0, 24) and g["overhead"] == slice(0, 8) and g["wrist"] == slice(8, 16)
    assert g["cameras"] == slice(0, 16) and g["instruction+proprio"] == slice(16, 24)
    h = tmp_path / "hyb"
    h.mkdir()
    h.joinpath("config.json").write_text('{"config": {"arch": "hybrid", "d_model": 4, "tokens_per_camera": 2, '
                                         '"cameras": ["overhead"]}}')
    assert token_groups(h) == {}
    rows = [{"tokens": "all", "spearman": 0.70, "mean_abs_error": 0.10},
            {"tokens": "wrist", "spearman": 0.71, "mean_abs_error": 0.10},
            {"tokens": "overhead", "spearman": 0.60, "mean_abs_error": 0.01}]
    assert choose(rows, "all", key=lambda r: r["tokens"])["tokens"] == "all"  # a tie in rho and error: the default
    rows[1]["mean_abs_error"] = 0.05
    assert choose(rows, "all", key=lambda r: r["tokens"])["tokens"] == "wrist"  # tied rho, lower error
