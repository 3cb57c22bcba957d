"""uesf_policy_node."""
