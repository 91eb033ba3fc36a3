# The family of issue 31's experiment (docs/cities.md, benchmarks/results/unseen_cities_plan.md):
# 24 training, 4 validation and 8 test cities, the paper's two buildings on top as a ninth test
# layout. Generate it where the sweep spec examples/sweeps/unseen_cities.yaml looks for it:
#   uavflow flow generate -c urban-family --spec examples/urban_family_unseen.yaml --out families/unseen
# Fields of uavflow.flow.family.FamilySpec (lengths in building heights h, times in h/U_inf).
name: unseen
count: 36
seed: 0
splits: [24, 4, 8]        # train, validation, test; the paper's layout comes on top, in test
buildings: [2, 4]
width: [0.3, 0.8]
height: [0.4, 1.5]
min_gap: 0.3
x_span: [-0.6, 2.6]
reynolds: [800, 1200]     # the built-in flow's 1000 inside
inflow_exponent: [0.12, 0.2]  # the built-in flow's 1/7 inside
