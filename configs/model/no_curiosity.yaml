# Table 4 ablation: the full world model, no intrinsic reward in behaviour learning.
curiosity: {enabled: false}
