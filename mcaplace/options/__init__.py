"""Every option of every stage, declared once: its type, default, check and help.

The command line (`mcaplace.cli`, through `command_line`), the batch manifest's checks (`mcaplace.batch.
manifest`, through `manifest`) and the option tables of the documentation (`docs/commands.md`: `python -m
mcaplace.options docs/commands.md` writes them through `tables`, a test checks them) are all made from
the declarations (`stages`, of the kinds of `kinds`). An options object checks itself when it is made
(`__post_init__`), so a stage never starts on a bad value, whoever made it: the command line, a manifest,
or Python code. Nothing here imports anything heavy, so that `mcaplace --help` and `mcaplace convert` do not
load numba or scikit-learn.
"""

from mcaplace.options.command_line import add_arguments, from_args
from mcaplace.options.kinds import (BOOL, FLOAT, INT, PATH, RATE, SCALES, SIZES, STR, Kind, Options, OptionError,
                                    build, declared, flag, opt)
from mcaplace.options.manifest import manifest_fields, manifest_value
from mcaplace.options.stages import (STAGE_OPTIONS, BatchOptions, ConvertOptions, EvaluateOptions, LiveOptions,
                                     MatchOptions, Recognising, RecordingInput, Topics, TrainOptions,
                                     shared_table_problem, stem_of, table_for)
from mcaplace.options.tables import BEGIN, END, option_tables, write_tables

__all__ = ["BEGIN", "BOOL", "END", "FLOAT", "INT", "PATH", "RATE", "SCALES", "SIZES", "STAGE_OPTIONS", "STR",
           "BatchOptions", "ConvertOptions", "EvaluateOptions", "Kind", "LiveOptions", "MatchOptions", "OptionError",
           "Options", "Recognising", "RecordingInput", "Topics", "TrainOptions", "add_arguments", "build", "declared",
           "flag", "from_args", "manifest_fields", "manifest_value", "opt", "option_tables", "shared_table_problem",
           "stem_of", "table_for", "write_tables"]
