"""Tests of actor/: the planner, the plan values, the node logic, the diagnosis."""
