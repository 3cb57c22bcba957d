"""uesf_sim_bridge."""
