"""Evaluation: the metrics of DESIGN.md, the methods judged by them, and the harness behind `sipose eval`."""
