"""The benchmark leaderboard: the frozen suite, reference data, jobs and backends, entries, statistics, tables."""
