"""The simulator's invariants checked over a randomized corpus of episodes.

    python benchmarks/invariant_corpus.py [--agent-steps 1000000] [--seed 0] [--case K]

Runs the cases of ``tests/sim/corpus.py`` (built-in ``small`` and ``large`` and generated
layouts, several warehouse options, random raw, adversarial and ``choose`` actions, random
commit orders), every step checked by the independent SPEC checker of
``tests/sim/simcheck.py``, until ``--agent-steps`` agent-steps have passed. Prints the
agent-steps checked, the layouts, the violations and the seconds it took; exits with 1 when
any case broke an invariant (each is named with what is needed to run it again:
``--seed S --case K``), 0 otherwise.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests" / "sim"))

from corpus import run_corpus, summary  # noqa: E402


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--agent-steps", type=int, default=1_000_000, help="at least this many")
    p.add_argument("--seed", type=int, default=0, help="the corpus seed (which cases)")
    p.add_argument("--case", type=int, default=None, help="run only this case of the corpus")
    p.add_argument("--max-violations", type=int, default=10, help="stop after this many")
    args = p.parse_args(argv)
    if not __debug__:  # the checks are assert statements
        print("invariant_corpus: run without python -O, which drops the checks", file=sys.stderr)
        return 2
    report = run_corpus(
        args.agent_steps,
        seed=args.seed,
        max_violations=args.max_violations,
        only=args.case,
        log=lambda msg: print(msg, file=sys.stderr, flush=True),
    )
    print("\n".join(summary(report)))
    return 1 if report.violations else 0


if __name__ == "__main__":
    sys.exit(main())
