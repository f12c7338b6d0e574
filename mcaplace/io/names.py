"""The names of the MCAP metadata records mcaplace writes, one per kind of file (read back by the stages,
`info` and `layout`), and the order files' names are taken in."""

import re

RECORDING_META = "mcaplace.recording"  # convert: where frames, times and positions came from
MODEL_META = "mcaplace.model"          # train: the model's configuration
MATCH_META = "mcaplace.match"          # match: the query, the model and what was answered
REPORT_META = "mcaplace.report"        # evaluate: the matches file a report adds to


def natural_key(name: str):
    """'2.png' before '10.png' (image folders, a bag's splits)."""
    return [int(part) if part.isdigit() else part.lower() for part in re.split(r"(\d+)", name)]
