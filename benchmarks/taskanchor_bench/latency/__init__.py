"""`taskanchor-bench latency`: the adapter's overhead per call, its growth with history, the cost
of each transport over its stack's floor, batching under concurrency, and compute efficiency.
One module per section; `command` runs them all and writes JSON, markdown and plots."""
