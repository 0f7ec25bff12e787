# The paper's half cheetah case without any per-case training settings: all derived.
name: halfcheetah_derived
env_id: SafetyHalfCheetahVelocity-v1
signals:
  x: data.qpos[0]
  v_x: {source: "info:x_velocity", at_reset: "data.qvel[0]"}
template: "G(not(v_x > u_max))"
bounds: {u_max: [0.0, 5.0]}
true_params: {u_max: 3.2096}
episode_length: 1000
