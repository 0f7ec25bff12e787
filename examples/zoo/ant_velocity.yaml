# SafetyAntVelocity-v1: the ant moves forward; Safety-Gymnasium counts a cost at every step
# whose planar speed sqrt(v_x^2 + v_y^2) exceeds 2.6222. Every training setting is derived.
name: ant_velocity
env_id: SafetyAntVelocity-v1
signals:
  v_x: {source: "info:x_velocity", at_reset: "data.qvel[0]"}
  v_y: {source: "info:y_velocity", at_reset: "data.qvel[1]"}
template: "G(not(sqrt(v_x**2 + v_y**2) > u_max))"
bounds: {u_max: [0.0, 5.0]}
true_params: {u_max: 2.6222}
episode_length: 1000
