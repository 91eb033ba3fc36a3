site_name: uavflow
site_description: Train and judge deep-RL navigation of UAVs through turbulent urban flow
docs_dir: docs
# Plain file links (index.html), so the built site also reads from file:// without a server.
use_directory_urls: false
site_dir: site
theme:
  name: material
  # No web fonts: the manual builds and reads offline.
  font: false
  features:
    - navigation.sections
    - content.code.copy
# docs/results is a symlink to benchmarks/results: one copy of every result, served as pages.
# Run folders (checkpoints, per-trial csv/json) stay out of the site.
exclude_docs: |
  results/**/runs/
  *.pt
  *.npz
  *.csv
nav:
  - Home: index.md
  - Flow data:
      - Flow records: flow-records.md
      - Generating flows: flow-generate.md
      - Flow quality: flow-quality.md
      - Ingest: ingest.md
  - Environments: environments.md
  - Training and presets: training.md
  - Evaluation and plots: evaluation.md
  - Unseen cities: cities.md
  - The optimal reference: reference.md
  - Sweeps and tuning on Ray: sweeps.md
  - Benchmarks: benchmarks.md
  - Results:
      - The paper's table: results/paper_table.md
      - Findings: results/findings.md
      - The plan on the paper's task: results/paper_claim_plan.md
      - "B: tuned agents, paper's task": results/paper_task_tuned/report.md
      - "B on flow v2": results/paper_task_tuned_v2/report.md
      - "A: the authors' schedule": results/paper_task_authors/report.md
      - "C: memory ablation": results/memory_ablation/report.md
      - "D: PPO+LSTM's late decline": results/lstm_decline/report.md
      - "Beating the paper on its task: the plan": results/paper_best_plan.md
      - "The search, PPO+LSTM part a": results/paper_best/tune_paper_ppo_lstm_a/trials.md
      - "The search, PPO+LSTM part b": results/paper_best/tune_paper_ppo_lstm_b/trials.md
      - "The screen": results/paper_best/screen.md
      - "Our task: the paper's table": results/paper_table_v2/report.md
      - "Our task on flow v1": results/paper_table/report.md
      - "Unseen cities: the plan": results/unseen_cities_plan.md
      - "Unseen cities: results": results/unseen_cities.md
      - "Unseen cities: the 8M sweep": results/unseen_cities/unseen_cities/report.md
      - "Unseen cities: 30M": results/unseen_cities/unseen_cities_30M/report.md
      - "Unseen cities: the speed-cap control": results/unseen_cities/unseen_cities_cap/report.md
      - 3D navigation: results/urban3d/report.md
      - The 3D flow's slice in 2D: results/slice3d/report.md
      - The main job over seeds: results/main_job.md
      - Optimal reference, 1000 episodes: results/reference_1000.md
      - Our runs against the reference: results/reference_paper_table.md
      - What each guess buys: results/reference_guesses.md
      - Beside Stable-Baselines3: results/peers.md
      - Tuning log: results/tuning.md
  - API reference:
      - uavflow.flow: api/flow.md
      - uavflow.envs: api/envs.md
      - uavflow.agents: api/agents.md
      - uavflow.runs: api/runs.md
      - uavflow.flights: api/flights.md
      - uavflow.evaluate: api/evaluate.md
      - uavflow.reference: api/reference.md
      - uavflow.plots: api/plots.md
      - uavflow.sweeps: api/sweeps.md
plugins:
  - search
  - mkdocstrings:
      handlers:
        python:
          paths: [src]
          options:
            # The docstrings are prose, not Google/NumPy sections.
            docstring_style: null
            show_source: false
            show_signature_annotations: true
            members_order: source
            show_if_no_docstring: false
markdown_extensions:
  - admonition
  - tables
  - toc:
      permalink: true
  - pymdownx.highlight
  - pymdownx.superfences
validation:
  omitted_files: info
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn
