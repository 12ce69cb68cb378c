from taskanchor_bench.latency.command import main

raise SystemExit(main())
