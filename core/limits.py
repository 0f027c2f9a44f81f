"""Upper bounds of the counts a command accepts (docs/cli.md lists them in each command's help).

A count beyond these is a typo or an attack, not a plan: ``--seeds 1000000`` or ``--steps
99999999999999999999`` would run until killed (or overflow int64 deep inside numpy), so they are
refused with one line before anything runs. Each bound is far above what the thesis's
experiments use (5 seeds, 1.5M steps, 4,000 index tasks, 1,000 distractors).
"""

from __future__ import annotations

MAX_STEPS = 100_000_000
"""Training steps of one run (the thesis's longest budget is 1.5M: Kitchen)."""
MAX_SEEDS = 100
"""Seeds of one command (``--seeds``; the thesis uses 5)."""
MAX_SEED = 2**31 - 1
"""Largest seed value (``--seed``, ``--seed-start``; env i of a run gets ``seed * 1000 + i``: ``core.seeding``)."""
MAX_WORKERS = 256
"""Worker processes of one command (``--workers``)."""
MAX_ENVS = 1024
"""Parallel envs of one agent (``num_envs``)."""
MAX_EPISODES = 100_000
"""Evaluation episodes (``eval_episodes``, ``--episodes``)."""
MAX_WORLDS = 10_000
"""Fresh worlds of an annex evaluation (``--worlds``)."""
MAX_INDEX_TASKS = 100_000
"""Task instances of an index fit or scale experiment (``--tasks``, ``--eval-tasks``)."""
MAX_EPOCHS = 1_000
"""Training passes of an index (``--epochs``)."""
MAX_DIM = 4_096
"""Key / query size of an index (``--dim``)."""
MAX_LIBRARY_SIZE = 10_000
"""Library size of ``optlib index scale --sizes`` (the options are held in memory)."""
MAX_BATCH = 16_384
"""Batched envs of ``optlib bench env --sizes``."""
MAX_REPEATS = 100
"""Repeats of a benchmark (``--repeats``)."""
MAX_RUN_ID = 2**63 - 1
"""Largest run id (SQLite's INTEGER)."""

MAX_BENCH_KEYS = 10_000_000
"""Keys of ``optlib bench retrieval``'s synthetic index (10M x 64 float32 is 2.6 GB)."""
