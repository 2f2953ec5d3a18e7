"""Self-contained HTML reports and their figures (speed traces, track maps, G-G envelopes).
"""

from ._html import (
    compare_report_html,
    data_credit,
    dataframe_table,
    figure_png,
    full_load_force,
    gg_envelope,
    gg_figure,
    html_report,
    mapping_table,
    new_figure,
    notes_list,
    save_figure,
    speed_trace_figure,
    track_map_figure,
    write_compare_report,
)
from ._figures import lap_figure

__all__ = [
    "compare_report_html",
    "data_credit",
    "dataframe_table",
    "figure_png",
    "full_load_force",
    "gg_envelope",
    "gg_figure",
    "html_report",
    "lap_figure",
    "mapping_table",
    "new_figure",
    "notes_list",
    "save_figure",
    "speed_trace_figure",
    "track_map_figure",
    "write_compare_report",
]
