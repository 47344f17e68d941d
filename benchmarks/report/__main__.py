"""``python -m benchmarks.report``: write docs/BENCHMARKS.md and its plots."""

from benchmarks.report.document import main

raise SystemExit(main())
