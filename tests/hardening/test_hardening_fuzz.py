"""Every decoder fuzzed: coverage-guided (atheris, 20 000 inputs each) and by the seeded
mutation engine. A `ProtocolError` is the decoder refusing input; anything else is a crash."""

from __future__ import annotations

from pathlib import Path

import pytest

from fuzz import engine
from fuzz.runner import atheris_available, run_many
from fuzz.seeds import CORPUS, read_corpus, seed_inputs
from fuzz.targets import SELECTORS, TARGETS

ATHERIS_INPUTS = 20_000
ENGINE_INPUTS = 5_000
ATHERIS_MISSING = atheris_available()


def test_the_committed_corpus_holds_every_seed() -> None:
    """`python -m fuzz.seeds` regenerates fuzz/corpus/ when the captures change."""
    for target, seeds in seed_inputs().items():
        on_disk = set(read_corpus(target))
        missing = [s for s in seeds if s not in on_disk]
        assert not missing, f"{target}: {len(missing)} seeds missing in {CORPUS / target}"


@pytest.mark.parametrize("target", list(TARGETS))
def test_seeds_pass_their_target(target: str) -> None:
    for seed in read_corpus(target):
        TARGETS[target](seed)


@pytest.mark.skipif(ATHERIS_MISSING is not None, reason=f"atheris: {ATHERIS_MISSING}")
def test_atheris_every_decoder(tmp_path: Path) -> None:
    """One bounded campaign per target, four subprocesses at a time."""
    results = run_many(list(TARGETS), ATHERIS_INPUTS, tmp_path, parallel=4, max_seconds=60)
    problems = []
    for target, result in results.items():
        print(result.as_dict())
        if result.crashes or result.hangs:
            problems.append(f"{target}: replay {(result.crashes + result.hangs)[0]}")
        elif result.error is not None:
            problems.append(f"{target}: {result.error}")
        elif result.inputs < ATHERIS_INPUTS:
            problems.append(f"{target}: only {result.inputs} inputs")
        elif target in SELECTORS and set(result.selectors) != set(SELECTORS[target]):
            problems.append(
                f"{target}: decoders never chosen: {set(SELECTORS[target]) - set(result.selectors)}"
            )
    assert not problems, "\n".join(problems)


@pytest.mark.parametrize("target", list(TARGETS))
def test_mutation_engine(target: str) -> None:
    result = engine.run(target, read_corpus(target), ENGINE_INPUTS, seed=20261212)
    assert not result.findings, [f.as_dict() for f in result.findings[:3]]
    assert result.inputs == ENGINE_INPUTS
