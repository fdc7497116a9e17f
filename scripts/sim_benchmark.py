"""PriorVLA vs pi0.5 full fine-tuning (and the few-shot ablations) on tasks the shipped base never saw.

    python scripts/sim_benchmark.py                                  # the Meta-World grid (resumable)
    python scripts/sim_benchmark.py --only priorvla/fewshot5         # one cell
    python scripts/sim_benchmark.py --report-only --docs docs/benchmark.md   # re-render the table
    python scripts/sim_benchmark.py --benchmark aloha                # the ALOHA grid (TransferCube mirrored)

See src/priorvla_jax/sim/benchmark.py for the grid and the output layout, docs/benchmark.md for results.
"""

from __future__ import annotations

from priorvla_jax.sim.benchmark import BenchmarkConfig, run, write_report


def main(bench: BenchmarkConfig, report_only: bool = False, docs: str | None = None) -> None:
    """Runs the grid's unfinished cells, then writes the report.

    Args:
        bench: the grid.
        report_only: only re-render report.md / report.png (and `docs`) from the finished cells.
        docs: a markdown file whose marked table block is replaced with the report's table.
    """
    if not report_only:
        run(bench, progress=True)
    print(write_report(bench, docs=docs))


if __name__ == "__main__":
    import tyro

    from priorvla_jax.errors import run_cli
    from priorvla_jax.training.host_memory import reexec_with_huge_pages

    reexec_with_huge_pages()
    run_cli(main, prog="sim_benchmark.py", config=(tyro.conf.OmitArgPrefixes,))
