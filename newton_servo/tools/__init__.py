"""Measurements of the software itself: throughput (bench), robustness under abuse (soak), the tape's gradient
against finite differences (grad check)."""
