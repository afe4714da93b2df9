"""cpu_kernels: oneDNN's kernels chosen before TensorFlow is imported (on by default for the
CNNs on x86, where TensorFlow leaves them off on CPUs without AVX-512; not for the MLPs), the
user's environment kept under auto, said in the run's first lines, recorded in the checkpoint."""
import json
import os
import subprocess
import sys

import h5py
import pytest

from keras_dqn import building, checkpoint
from tests.conftest import ROOT

X86 = building.on_x86()


@pytest.mark.parametrize("setting, cnn, environment, expected", [
    ("onednn", False, None, "1"), ("eigen", True, None, "0"), ("eigen", True, "1", "0"),
    ("auto", True, "0", "0"), ("auto", False, None, None),
    ("auto", True, None, "1" if X86 else None)])
def test_the_setting_sets_tensorflows_switch(monkeypatch, setting, cnn, environment, expected):
    monkeypatch.setenv("TF_ENABLE_ONEDNN_OPTS", "")  # recorded, so undone after the test
    monkeypatch.delenv("TF_ENABLE_ONEDNN_OPTS")
    if environment is not None:
        monkeypatch.setenv("TF_ENABLE_ONEDNN_OPTS", environment)
    building.choose_cpu_kernels(setting, cnn)
    assert os.environ.get("TF_ENABLE_ONEDNN_OPTS") == expected


@pytest.mark.parametrize("preset, setting, expected", [
    ("thesis", "auto", "onednn" if X86 else "eigen"), ("thesis", "eigen", "eigen"),
    ("cartpole", "auto", None)])  # None: TensorFlow's own choice on this CPU
def test_a_run_says_and_records_the_kernels_it_ran_with(tmp_path, preset, setting, expected):
    environment = {k: v for k, v in os.environ.items() if k != "TF_ENABLE_ONEDNN_OPTS"}
    if expected is None:  # eigen on an AMD EPYC, onednn on an Intel with AVX512-VNNI (TF's rule)
        expected = subprocess.run(
            [sys.executable, "-c", "import tensorflow; from keras_dqn.precision import "
             "cpu_kernels; print(cpu_kernels())"], capture_output=True, text=True, cwd=ROOT,
            env=environment, timeout=300, check=True).stdout.split()[-1]
    run = tmp_path / "run"
    done = subprocess.run(
        [sys.executable, str(ROOT / "main.py"), "--config", preset, "--steps", "120",
         "--seed", "0", "--run-dir", str(run), "--set", "learn_start=50", "memory_size=500",
         "tensorboard=0", "plot_every=0", "eval_every=0", f"cpu_kernels={setting}"],
        capture_output=True, text=True, cwd=ROOT, env=environment, timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
    assert f"float32, {expected} CPU kernels)" in done.stdout
    with h5py.File(run / "checkpoint.h5", "r") as handle:
        meta = json.loads(handle[checkpoint.GROUP].attrs["meta"])
    assert (meta["precision"], meta["cpu_kernels"]) == ("float32", expected)
