"""One run: its configuration, the builder that makes and wires its blocks and checks
them once, running the loop, the record (ticks.parquet, summary.json), the metrics and
the timing statistics.
"""
