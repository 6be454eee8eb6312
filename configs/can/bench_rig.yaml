# A bench rig: two MIT-mode actuators on one CAN bus, driven through bridges/can_bridge.py.
#
# interface / channel / bitrate go to python-can's can.Bus: `virtual` (in-process, for tests and the
# simulated motor in bridges/can_sim_motor.py), `socketcan` with channel can0 on Linux, `pcan`, `slcan`, ...
# The motors reply on host_id with their own id in byte 0 (Mini-Cheetah / CubeMars convention).
# slot: the index of the motor in the runtime's motor-order arrays (n_slots wide).
# ranges: the driver firmware's P_MIN/P_MAX, V_MIN/V_MAX, KP_MAX, KD_MAX, T_MIN/T_MAX: they must match the
# firmware exactly, or every value is scaled wrong. Below: p +-12.5 rad, kp 500, kd 5 as in the Mini-Cheetah
# firmware; velocity and torque bounds differ from model to model: copy them from your driver.
name: bench_rig
interface: virtual
channel: bench_rig
bitrate: 1000000
host_id: 0
n_slots: 29
state_timeout_s: 0.1
startup_timeout_s: 1.0
set_zero_on_start: false

motors:
  - name: left_knee_joint
    slot: 3
    can_id: 1
    ranges: &mit_ranges
      p_min: -12.5
      p_max: 12.5
      v_min: -50.0
      v_max: 50.0
      kp_max: 500.0
      kd_max: 5.0
      t_min: -18.0
      t_max: 18.0
  - name: right_knee_joint
    slot: 9
    can_id: 2
    ranges: *mit_ranges
