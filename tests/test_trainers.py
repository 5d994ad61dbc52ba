"""The process's trainers (gem_mjx/host/trainers.py): one per set of compiled programs, and
the host-only fields that the key leaves out are read by no module that builds a program."""

import ast
import dataclasses
from pathlib import Path

import pytest

from gem_mjx import config
from gem_mjx.host import trainers

ROOT = Path(__file__).resolve().parents[1]
# The modules whose functions are traced into the device programs: gem_mjx's top level but the
# config and the CLI (the host side lives in gem_mjx/host/).
DEVICE_MODULES = sorted(p for p in (ROOT / "gem_mjx").glob("*.py") if p.name not in ("config.py", "cli.py"))

BASE = ["algo=tdmpc2", "preset=tiny", "task=cartpole-balance", "num_envs=2", "seeds=1"]


def test_host_only_fields_exist_and_the_key_resets_exactly_them():
    cfg = config.load(BASE + ["steps=1234", "seed=5", "eval_every=77", "run_dir=/tmp/x", "progress=false",
                              "checkpoint_every=9", "keep=2", "save_replay=false"])
    key = trainers.program_key(cfg)
    defaults = config.Config()
    for section, names in trainers.HOST_ONLY.items():
        for name in names:
            got = getattr(key if section is None else getattr(key, section), name)
            assert got == getattr(defaults if section is None else getattr(defaults, section), name), (section, name)
    # Every other field is kept as it was.
    for section in dataclasses.fields(cfg):
        value, kept = getattr(cfg, section.name), getattr(key, section.name)
        if dataclasses.is_dataclass(value):
            for f in dataclasses.fields(value):
                if f.name not in trainers.HOST_ONLY.get(section.name, ()):
                    assert getattr(kept, f.name) == getattr(value, f.name), (section.name, f.name)
    assert trainers.program_key(key) == key


def test_jobs_that_differ_in_host_only_fields_share_one_trainer_and_others_do_not():
    trainers.clear()
    first, memory = trainers.trainer_for(config.load(BASE + ["steps=100", "run_dir=/tmp/a"]))
    second, again = trainers.trainer_for(config.load(BASE + ["steps=900", "run_dir=/tmp/b", "seed=3"]))
    assert second.chunk is first.chunk and second.evaluate is first.evaluate and again == memory
    assert second.cfg.train.steps == 900 and second.cfg.logging.run_dir == "/tmp/b"  # its own config
    other, _ = trainers.trainer_for(config.load(BASE + ["steps=100", "lr=1e-4"]))
    assert other.chunk is not first.chunk
    trainers.clear()


def _host_only_reads(tree: ast.AST) -> list[tuple[int, str]]:
    unique = {n for section, names in trainers.HOST_ONLY.items() for n in names if n not in ("steps", "seed")}
    sections = {s for s in trainers.HOST_ONLY if s is not None}
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Attribute):
            chain = isinstance(node.value, ast.Attribute) and node.value.attr in sections
            if node.attr in unique or (chain and node.attr in trainers.HOST_ONLY[node.value.attr]):
                found.append((node.lineno, node.attr))
        if isinstance(node, (ast.Assign, ast.AnnAssign)) and isinstance(node.value, ast.Attribute) \
                and node.value.attr in sections:  # an alias such as `t = cfg.train` would hide its reads
            found.append((node.lineno, f"alias of .{node.value.attr}"))
    return found


@pytest.mark.parametrize("path", DEVICE_MODULES, ids=lambda p: p.name)
def test_no_device_module_reads_a_host_only_field(path):
    found = _host_only_reads(ast.parse(path.read_text()))
    assert not found, [f"{path.relative_to(ROOT)}:{line} reads {name}" for line, name in found]


def test_the_check_finds_a_host_only_read():
    found = _host_only_reads(ast.parse("def f(cfg):\n    t = cfg.train\n    return cfg.train.steps + cfg.train.eval_every\n"))
    assert sorted(name for _, name in found) == ["alias of .train", "eval_every", "steps"]
