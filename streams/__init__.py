"""Task streams (``optlib.streams``): the library grows as tasks come, and later tasks reuse what earlier ones learnt.

A stream file (TOML) lists tasks of one env family. For each task, in order, and for each seed:

1. **retrieve** the task's options from the seed's library (``retrieval = "index"``, the
   default: the env's retrieval index, top-p over what the agent sees of the task's world - no
   planner at run time, only the index's training labels came from it; ``"planner"``: the
   recipe's options that the library holds, an ORACLE for ablations only) plus the options
   annexed earlier in the stream (the thesis's first heuristic: a base policy learnt on task 1
   is offered to task 2 as a new option);
2. **train** the augmented agent (those options + the base network) and store the run;
3. **baseline**: when annexed options were offered, train the same task with the same budget
   and seed without them (the base network has to learn the missing part again) - the
   forward-transfer comparison;
4. **record** the trained agent's own episodes (:mod:`optlib.adaptation.experience`),
   **refit** the keys of the annexed options it was offered from the successful episodes of the
   tasks so far (``refit_keys``; OI-HRL's rule) and **annex** the run's base network from them
   (:func:`optlib.annexation.annex.annex`: no planner, no removed option); a refusal
   (duplicate, no consistent subtask, unreliable option) is recorded, and the stream goes on.

The seed's retrieval index is fitted over its library without the removed options, so the
tasks they were needed for are the index's gap, where a newly annexed option's key is sent
before the agent has used it there (:mod:`optlib.streams.retrieve`).

At the end every earlier task is solved again with the final library, its options retrieved
again (**retention**, which can fail: an option no longer retrieved is not there). Each seed has its own library (``--db`` is seed 0's, the others go to
``OUT/seed-<s>.db``, which a rerun replaces only if this stream made them), seeded with the
env's pre-encoded options minus the stream's ``remove`` list (the options retrieval "misses"
all along). The stream's ``name`` names its output folder, so it is a plain name (no ``/``).
The shipped streams live in ``streams/data/`` (:func:`resolve_stream_file`).

Stream file::

    name = "craftworld-stream"
    env = "craftworld"
    remove = ["use_workshop0"]          # never in the stream's libraries
    [defaults]                          # any task key; these are the built-in defaults
    steps = 40000
    retrieval = "index"
    [index]                             # the index fitted if the library has none
    tasks = 1000
    [[task]]
    task = "plank"
    [[task]]
    task = "hammer"

Task keys: ``task`` (required), ``steps``, ``options`` (explicit list instead of retrieval),
``retrieval`` (index | planner: the oracle), ``top_p``, ``annex`` (bool), ``abstraction`` (none |
held-object), ``baseline`` (bool), ``relocate_after_option`` (bool), ``mode`` (teleport |
primitive), ``eval_episodes``, ``window``, ``log_every``, ``num_envs``, ``name`` (the annexed
option's name), ``duplicates`` (refuse | skip: a learnt subtask that repeats a library option),
``learner`` (rl | imitation), ``refit_keys`` (bool), ``preset`` (a named set of ``AgentConfig`` overrides: default |
tuned | thesis, applied before ``config``), ``config`` (a table of any other ``AgentConfig``
field).
"""

from optlib.streams.report import write_report
from optlib.streams.retrieve import prepare_library, retrieve_options
from optlib.streams.run import run_seed, run_stream
from optlib.streams.spec import STREAMS_DIR, TASK_KEYS, StreamSpec, TaskSpec, load_stream
from optlib.streams.summary import TABLE_COLUMNS, steps_to_success, summarise

__all__ = [
    "STREAMS_DIR",
    "TABLE_COLUMNS",
    "TASK_KEYS",
    "StreamSpec",
    "TaskSpec",
    "load_stream",
    "prepare_library",
    "retrieve_options",
    "run_seed",
    "run_stream",
    "steps_to_success",
    "summarise",
    "write_report",
]
