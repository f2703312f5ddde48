"""Scan jobs and the worker: submission, the queue, running, pausing, resuming after a crash."""
