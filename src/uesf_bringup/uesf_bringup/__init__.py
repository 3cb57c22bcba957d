"""uesf_bringup."""
