"""The paper's reproduction: its numbers as data, the runs that measure ours, the report and figures."""
