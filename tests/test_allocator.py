"""runtime.malloc: glibc keeps freed big blocks for reuse (checked in subprocesses: the setting
is process-wide, and the test process keeps glibc's defaults)."""

import subprocess
import sys
from pathlib import Path

import pytest
from hydra import compose, initialize_config_dir
from omegaconf import OmegaConf

from dgecn.allocator import configure_malloc
from dgecn.run import configure_runtime

ROOT = Path(__file__).resolve().parents[1]

# One thread: with worker threads allocating too, glibc may serve a block from another arena
# when the main one is busy, which makes the count depend on the load (CI once saw 3 fresh blocks
# of 8 with reuse). The fewest faults of three rounds of eight blocks is what the setting decides.
_FAULTS = """
import resource, sys, torch
torch.set_num_threads(1)
from dgecn.allocator import configure_malloc
changed = configure_malloc(sys.argv[1])
for _ in range(8):  # the first 64 MiB blocks are new pages either way, while the heap settles
    torch.ones(16 * 2**20).sum()
rounds = []
for _ in range(3):
    r0 = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
    for _ in range(8):
        torch.ones(16 * 2**20).sum()  # allocated, written, freed
    rounds.append(resource.getrusage(resource.RUSAGE_SELF).ru_minflt - r0)
print(changed, min(rounds))
"""


def _faults(mode: str) -> tuple[bool, int]:
    out = subprocess.run([sys.executable, "-c", _FAULTS, mode], capture_output=True, text=True, check=True, cwd=ROOT).stdout.split()
    return out[0] == "True", int(out[1])


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="glibc's mallopt")
def test_reuse_serves_a_freed_big_tensor_again_without_new_pages():
    """Eight 64 MiB tensors one after the other (after eight to settle; the fewest of three rounds):
    with glibc's defaults each is a fresh mmap (16384 page faults of 4 KiB each); with reuse the
    heap hands the freed block back."""
    changed, system = _faults("system")
    assert not changed and system > 8 * 16384 // 2
    changed, reuse = _faults("reuse")
    assert changed and reuse < system / 4  # at most a block or two still settling


def test_a_bad_malloc_mode_names_the_option():
    with pytest.raises(ValueError, match="runtime.malloc must be one of reuse|system"):
        configure_malloc("jemalloc")
    with initialize_config_dir(config_dir=str(ROOT / "conf"), version_base="1.3"):
        for name in ("train", "eval", "predict"):
            cfg = compose(name, overrides=["paths.output_dir=unused", *(["ckpt_path=x", "input=y"] if name == "predict" else [])])
            assert OmegaConf.select(cfg, "runtime.malloc") == "reuse"
        cfg = compose("train", overrides=["paths.output_dir=unused", "runtime.malloc=bogus"])
    with pytest.raises(ValueError, match="runtime.malloc"):
        configure_runtime(cfg)


# Every benchmark module (what a new one adds is checked too); common.py is their shared code.
BENCHMARKS = tuple(sorted(p.stem for p in (ROOT / "dgecn" / "benchmarks").glob("*.py") if p.stem not in ("__init__", "common")))

# One process for all (each import of the stack costs ~8 s): configure_program with system, then
# with the default; then every benchmark's ``__main__`` with a bad runtime.malloc, which must
# fail naming it before the benchmark reads its arguments.
_PROGRAM = """
import runpy, sys
from dgecn.benchmarks.common import configure_program
print(configure_program(["--ckpt", "x.ckpt", "runtime.malloc=system"]), configure_program(["--ckpt", "x.ckpt", "profile=cpu_long"]))
for name in sys.argv[1:]:
    sys.argv = [name, "runtime.malloc=bogus"]
    try:
        runpy.run_module("dgecn.benchmarks." + name, run_name="__main__")
        print(name, "ran")
    except ValueError as e:
        print(name, "runtime.malloc must be one of reuse|system, got 'bogus'" in str(e))
    except SystemExit:  # its argument parser's: it never read runtime.malloc
        print(name, "exited")
"""


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="glibc's mallopt")
def test_a_benchmark_run_as_a_program_takes_the_runtime_group():
    """``configure_program``: conf/runtime's default (reuse) unless the command line's
    runtime.malloc says otherwise, the benchmark's own arguments left to it; and every
    ``python -m dgecn.benchmarks.<name>`` applies it first (a test calling ``main()`` keeps its
    process's allocator)."""
    out = subprocess.run([sys.executable, "-c", _PROGRAM, *BENCHMARKS], capture_output=True, text=True, check=True, cwd=ROOT).stdout
    lines = out.strip().splitlines()[-len(BENCHMARKS) - 1:]
    assert lines[0] == "False True"
    assert lines[1:] == [f"{name} True" for name in BENCHMARKS]
