"""Several training runs at once on a CPU share its cores out, instead of each taking all of them."""

from __future__ import annotations

import os

from newton_servo.study.driver import worker_threads


def test_cpu_workers_share_the_cores(monkeypatch):
    monkeypatch.delenv("OMP_NUM_THREADS", raising=False)
    monkeypatch.setattr(os, "cpu_count", lambda: 16)
    assert worker_threads("cpu", 2) == 8
    assert worker_threads("cpu", 5) == 3
    assert worker_threads("cpu", 32) == 1  # at least one each
    assert worker_threads("cuda:0", 8) is None  # a GPU's workers keep the libraries' default


def test_a_users_thread_setting_is_kept(monkeypatch):
    monkeypatch.setenv("OMP_NUM_THREADS", "4")
    assert worker_threads("cpu", 2) is None
