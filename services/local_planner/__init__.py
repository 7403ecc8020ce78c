"""Onboard local planner: VFH+ avoidance (vfh), carrot follower (follower), safety policy
(policy), their combination (planner.LocalPlanner), a 2-D closed-loop harness (sim2d) and the
``zenav bench vfh`` benchmark (bench).  The Zenoh shell is service.py."""
