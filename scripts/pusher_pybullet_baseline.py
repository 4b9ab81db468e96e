#!/usr/bin/env python3
"""PyBullet baseline for `alpaca bench sim --app pusher` (issue 3).

A scene comparable to the Pusher: a 2-link torque-driven arm (revolute joints,
velocity motors disabled, torques set every control step), a ball resting on a
ground plane, four walls, 12 sub-steps of 1/240 s per 50 ms control step,
uniformly random torques (PyBullet is 3-D, so the ball also touches the ground;
that is the scene the report's simulator ran). Prints one JSON line with control
steps per second on one core (PyBullet is single-threaded here).
"""
import json
import random
import sys
import time

import pybullet as p


def build():
    p.resetSimulation()
    p.setGravity(0, 0, -9.81)
    p.setTimeStep(1.0 / 240.0)
    plane = p.createCollisionShape(p.GEOM_PLANE)
    p.createMultiBody(0, plane)
    # Four walls of a 1 m x 1 m pen.
    for (x, y, hx, hy) in [(0.525, 0, 0.025, 0.55), (-0.525, 0, 0.025, 0.55), (0, 0.525, 0.55, 0.025), (0, -0.525, 0.55, 0.025)]:
        w = p.createCollisionShape(p.GEOM_BOX, halfExtents=[hx, hy, 0.05])
        p.createMultiBody(0, w, basePosition=[x, y, 0.05])
    # Two-link arm on a fixed base at the centre (links 0.30 m and 0.25 m).
    base = p.createCollisionShape(p.GEOM_CYLINDER, radius=0.02, height=0.02)
    l1 = p.createCollisionShape(p.GEOM_BOX, halfExtents=[0.15, 0.015, 0.015])
    l2 = p.createCollisionShape(p.GEOM_BOX, halfExtents=[0.125, 0.015, 0.015])
    arm = p.createMultiBody(
        baseMass=0,
        baseCollisionShapeIndex=base,
        basePosition=[0, 0, 0.04],
        linkMasses=[1.0, 0.6],
        linkCollisionShapeIndices=[l1, l2],
        linkVisualShapeIndices=[-1, -1],
        linkPositions=[[0, 0, 0], [0.30, 0, 0]],
        linkOrientations=[[0, 0, 0, 1], [0, 0, 0, 1]],
        linkInertialFramePositions=[[0.15, 0, 0], [0.125, 0, 0]],
        linkInertialFrameOrientations=[[0, 0, 0, 1], [0, 0, 0, 1]],
        linkParentIndices=[0, 1],
        linkJointTypes=[p.JOINT_REVOLUTE, p.JOINT_REVOLUTE],
        linkJointAxis=[[0, 0, 1], [0, 0, 1]],
    )
    for j in range(2):
        p.setJointMotorControl2(arm, j, p.VELOCITY_CONTROL, force=0)
    ball = p.createCollisionShape(p.GEOM_SPHERE, radius=0.025)
    p.createMultiBody(0.05, ball, basePosition=[0.3, 0.2, 0.025])
    return arm


def main():
    episodes = int(sys.argv[1]) if len(sys.argv) > 1 else 20
    p.connect(p.DIRECT)
    rng = random.Random(0)
    steps = 0
    elapsed = 0.0
    for _ in range(episodes):
        arm = build()
        t0 = time.perf_counter()
        for _ in range(200):
            p.setJointMotorControlArray(arm, [0, 1], p.TORQUE_CONTROL, forces=[rng.uniform(-1.5, 1.5), rng.uniform(-0.75, 0.75)])
            for _ in range(12):
                p.stepSimulation()
            # Read the state like an environment would.
            p.getJointStates(arm, [0, 1])
            steps += 1
        elapsed += time.perf_counter() - t0
    print(json.dumps({"baseline": "pybullet", "version": p.getAPIVersion(), "episodes": episodes,
                      "one_core_steps_per_s": round(steps / elapsed), "ms_per_200_step_episode": round(elapsed / episodes * 1e3, 3)}))


if __name__ == "__main__":
    main()
