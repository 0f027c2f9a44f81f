"""CraftWorld: the thesis's crafting gridworld, its options and planner.

The door for other parts is ``optlib.envs.craftworld.api``; see docs/envs/craftworld.md.
"""
