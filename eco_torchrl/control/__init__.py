"""Model-predictive controllers (Zhu et al. 2020 MPC and its eco variant) as TensorDict policies."""
