"""``pip install roboart-*.whl && roboart dashboard`` opens the bundled sample, outside any checkout.

The built wheel goes (``--no-deps``) into a fresh venv that reuses the installed dependencies
(tests/packaging/venvs.py), and its own ``roboart`` console script runs from a folder that is not the
checkout, with a fresh HOME: ``roboart dashboard --check`` takes the page's loading path (sample
config, snapshot, run store) and prints it without serving.
"""
import subprocess

from venvs import clean_env, fresh_venv


def test_installed_wheel_opens_the_bundled_sample(built_wheel, tmp_path):
    py = fresh_venv(tmp_path / "venv")
    subprocess.run([str(py), "-m", "pip", "install", "--no-deps", "-q", str(built_wheel)], check=True,
                   capture_output=True, cwd=tmp_path)
    where = subprocess.run([str(py), "-c", "import roboart.core, pathlib; print(pathlib.Path(roboart.core.__file__).parent.parent)"],
                           check=True, capture_output=True, text=True, cwd=tmp_path).stdout.strip()
    assert where.startswith(str(tmp_path / "venv")), where  # the wheel's copy, not the checkout
    work = tmp_path / "elsewhere"
    work.mkdir()
    got = subprocess.run([str(tmp_path / "venv" / "bin" / "roboart"), "dashboard", "--check"], capture_output=True,
                         text=True, cwd=work, env=clean_env(tmp_path / "home"), timeout=300)
    assert got.returncode == 0, got.stdout + got.stderr
    out = got.stdout
    assert f"sample data: {where}/sample_data" in out
    assert f"sample run: {tmp_path / 'home'}/.cache/roboart/sample-run-" in out
    policies = [line for line in out.splitlines() if line.startswith("policy ")]
    assert len(policies) == 2 and all("12 factor(s) scored" in line for line in policies), out
    assert all("truth file" in line and "sample_data/policies/" in line for line in policies), out
    assert "not there" not in out and "missing" not in out
