"""Subcommands of `strata`, one module each.

Each module may define `register(subparsers)`, adding its parser(s) and setting `func` (a
callable taking the parsed `argparse.Namespace` and returning an exit status). A module may
also define `register_bench(bench_subparsers)` to add a `strata bench <name>` benchmark.
Modules import their heavy dependencies inside the handlers so `--help` stays fast.
"""
