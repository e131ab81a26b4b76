name: plugin_k
base: lqr.yaml
grid:
  plant.params.k: [1.0, 3.0]
