"""Reports: figures, comparisons with a reference (``compare``), the paper's Section 4 reproduced
(``reproduce``) and the fault report.

Takes every stage above (it runs simulations, estimates and calibrations); gives PNG figures,
CSV tables and Markdown reports.  Nothing below this package imports it.
"""
