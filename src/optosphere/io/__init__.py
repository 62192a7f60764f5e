"""Files: sensor logs in, attitude files out (CSV and CSV.gz, parsed and formatted in C when built).

Takes paths; gives :class:`Log` (``t`` (n,) s, ``counts`` (n, N, 2), NaN = no reading) and reads
or writes attitude tables (``t``, quaternion w first, Euler Z-Y-X deg), always atomically.
"""

from ._csv import EXACT, atomic_write_text, write_csv
from .attitude import ATTITUDE_COLUMNS, read_attitude, write_attitude
from .log import Log, read_log

__all__ = ["Log", "read_log", "read_attitude", "write_attitude", "write_csv", "atomic_write_text",
           "ATTITUDE_COLUMNS", "EXACT"]
