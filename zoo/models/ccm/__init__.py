"""CCM: crossmodal compensation model (Lee et al., ICRA 2021) and its ablations."""
