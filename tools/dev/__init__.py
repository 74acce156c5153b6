"""Development tools, run from a checkout and not installed: benchmarks, the latency rig,
fuzzers, the soak, the security rig, the sandbox and the build backend
(``.venv/bin/python -m tools.dev.<name>`` from the checkout's root)."""
