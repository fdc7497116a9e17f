"""PriorVLA vs pi0.5 full fine-tuning (and the few-shot ablations) on tasks the shipped base never saw.

    python scripts/grid.py                                  # the Meta-World grid (resumable)
    python scripts/grid.py --only priorvla/fewshot5         # one cell
    python scripts/grid.py --report-only --docs docs/grid.md # re-render the table
    python scripts/grid.py --benchmark aloha                # the ALOHA grid (TransferCube mirrored)

See src/priorvla_jax/grid.py for the grid and the output layout, docs/grid.md for results.
"""

from __future__ import annotations

from priorvla_jax.grid import GridConfig, run, write_report


def main(bench: GridConfig, report_only: bool = False, docs: str | None = None) -> None:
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
    run_cli(main, prog="grid.py", config=(tyro.conf.OmitArgPrefixes,))
