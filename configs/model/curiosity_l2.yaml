# Ablation: Eq. 15's curiosity as the paper writes it, the L2 distance between the fast and the slow branch's
# deterministic states (what runs used before `curiosity.form` existed), instead of the priors' disagreement.
curiosity: {form: deter_l2}
