"""``lapsim textbook``: the textbook's worked examples through the FMUs."""

from __future__ import annotations

from ._common import add_subcommand, check_output_paths, write_outputs


def add_parser(commands) -> None:
    """The ``textbook`` subcommand: its options, and :func:`run` to run it."""
    textbook = add_subcommand(commands, "textbook", "run the textbook's worked examples through the FMUs, "
                                                    "beside the book's figures")
    textbook.add_argument("--json", default=None, help="write every example's figures as JSON here")
    textbook.add_argument("--report", default=None, help="write an HTML report with the example plots here")
    textbook.set_defaults(run=run)


def run(args) -> int:
    from lapsim.textbook import report_html, results_json, run_examples, summary_lines

    check_output_paths({"--json": args.json, "--report": args.report}, {})
    results = run_examples()
    print("\n".join(summary_lines(results)))
    write_outputs([(args.json, results_json(results) if args.json else None),
                    (args.report, report_html(results) if args.report else None)])
    return 0
