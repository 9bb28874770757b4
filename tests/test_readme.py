"""The README's Python examples run as written and print what they say."""
import re
import subprocess
import sys
from pathlib import Path

README = Path(__file__).resolve().parents[1] / "README.md"


def _blocks():
    return re.findall(r"```python\n(.*?)```", README.read_text(), flags=re.S)


def test_readme_quickstart_runs_and_prints_its_comment(tmp_path):
    code = _blocks()[0]
    out = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    promised = re.search(r"print\(res.status, res.samples, res.transmissions\)\s+# (.*)", code).group(1)
    assert out.stdout.strip() == promised.strip()
    assert (tmp_path / "run.png").stat().st_size > 10_000


def test_readme_example_block_runs(tmp_path):
    code = _blocks()[1].replace("23.0", "0.5")
    out = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr


def test_readme_batch_block_runs(tmp_path):
    blocks = _blocks()
    code = blocks[0] + "\n" + blocks[2].replace("size=(1000, 2)", "size=(4, 2)").replace("10.0,", "1.0, workers=1,")
    code += "\nassert len(df) == 4 and set(df['status']) == {'success'}\n"
    out = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr


def test_readme_user_w_block_runs_compiled(tmp_path):
    blocks = _blocks()
    code = blocks[0] + "\n" + blocks[3] + """
import dataclasses
s2 = nqcs.NetworkedSystem(plant=plant, controller=controller, networks=[dataclasses.replace(net, trigger=trigger)])
r = nqcs.simulate(s2, 2.0, xp0=[1.0, 0.0], xr0=[0.0, 0.0], seed=1, engine="fast")
assert r.meta["engine"] == "fast" and r.success, r.meta
ref = nqcs.simulate(s2, 2.0, xp0=[1.0, 0.0], xr0=[0.0, 0.0], seed=1, engine="reference")
assert (r.event_transmitted == ref.event_transmitted).all()
assert r.agrees_with(ref, atol=1e-9) and r != ref
s3 = nqcs.NetworkedSystem(plant=plant, controller=controller,
                          networks=[dataclasses.replace(net, trigger=trigger, protocol=Greedy())])
r3 = nqcs.simulate(s3, 2.0, xp0=[1.0, 0.0], xr0=[0.0, 0.0], seed=1, engine="fast")
assert r3.meta["engine"] == "fast", r3.meta["engine_info"]
ref3 = nqcs.simulate(s3, 2.0, xp0=[1.0, 0.0], xr0=[0.0, 0.0], seed=1, engine="reference")
assert r3.agrees_with(ref3, atol=1e-9)
tod = nqcs.simulate(nqcs.NetworkedSystem(plant=plant, controller=controller, networks=[dataclasses.replace(
    net, trigger=trigger, protocol="try-once-discard")]), 2.0, xp0=[1.0, 0.0], xr0=[0.0, 0.0], seed=1)
assert (tod.event_node == r3.event_node).all()          # the greedy protocol is TOD
"""
    out = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stderr
