# Table 4 ablation: the fast branch without its identity path (h_t = u * c).
model: {transition: no_residual}
