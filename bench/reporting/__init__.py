"""Reporting: tables, statistics, verdicts, figures, the report, the seed paper's reproduction and exports."""
