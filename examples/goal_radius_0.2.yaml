# The goal case at the hazard radius the paper's authors ran (Safety-Gymnasium's own 0.2);
# cospec's built-in goal uses the 0.4 the paper prints. Every radius-0.2 figure in the README
# comes from this file:  cospec run examples/goal_radius_0.2.yaml --preset standard
base: goal
options: {hazard_radius: 0.2}
