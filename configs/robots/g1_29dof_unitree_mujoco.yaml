# Unitree G1, 29 DoF, as Unitree's Python simulator unitree_mujoco models it (gvhc run --peer unitree-mujoco
# takes this config unless --robot is given). The same robot as g1_29dof but for some gains.
#
# Why: that simulator computes the PD torque kp (q* - q) + kd (dq* - dq) when a command arrives, from its
# sensor readings, which date from the start of its last 5 ms physics step, and holds it over the next one:
# an explicit PD one step late. With the feet off the floor (the robot on its elastic band, where a stand
# starts) the inertia about a foot joint is its link plus the model's 0.01 kg m^2 armature: 0.012 (ankle pitch),
# 0.010 (ankle roll), 0.019 (hip yaw) kg m^2. For that delayed loop the spectral radius at g1_29dof's standing
# gains is 1.76 (ankle pitch 300/6), 1.53 (ankle roll 150/4), 1.03 (hip yaw 150/3), and 1.15 for DAMP's hip yaw
# kd 5: they diverge (measured: ankle pitch at 58 rad/s 0.37 s into STAND). Here: ankles 100/1 and 80/1, hip yaw
# 150/2, DAMP hip yaw 2: at most 0.97. Every other gain is already below 0.97 and stays as it is.
# On the floor a PD-only stand under that late PD is fragile (README, "Using it with Unitree's tools").
extends: g1_29dof
name: g1_29dof_unitree_mujoco
gains:
  stand:
    kp: [150, 150, 150, 200, 100, 80,  150, 150, 150, 200, 100, 80,  300, 300, 300,
         100, 100, 50, 50, 20, 20, 20,  100, 100, 50, 50, 20, 20, 20]
    kd: [3, 3, 2, 5, 1, 1,  3, 3, 2, 5, 1, 1,  3, 3, 3,
         2, 2, 2, 2, 1, 1, 1,  2, 2, 2, 2, 1, 1, 1]
damping_kd: [5, 5, 2, 5, 2, 2,  5, 5, 2, 5, 2, 2,  5, 2, 2,
             2, 2, 2, 2, 1, 0.5, 0.5,  2, 2, 2, 2, 1, 0.5, 0.5]
