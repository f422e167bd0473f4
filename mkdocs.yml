site_name: clfusion
site_description: Multimodal continual learning for robots (exFeCAM)
repo_url: ""
docs_dir: docs
site_dir: site
strict: true
theme:
  name: readthedocs
hooks:
  - tools/mkdocs_cli.py
validation:
  links:
    not_found: warn
    absolute_links: warn
    unrecognized_links: warn
nav:
  - Home: index.md
  - Getting started: getting-started.md
  - Concepts: concepts.md
  - Architecture: architecture.md
  - Tutorials:
      - Experiments in Python: python.md
      - Bring your own data: data.md
      - A model a robot can use: model.md
      - A scikit-learn estimator: estimator.md
      - A pretrained camera backbone: backbone.md
      - Writing a strategy plugin: strategy-plugin.md
      - Writing a modality plugin: modality-plugin.md
      - Loggers: loggers.md
      - Semi-supervised runs and tuning: ssl.md
      - ROS: ros.md
  - Reference:
      - Strategies: strategies.md
      - Streams and metrics: stream.md
      - Experiments: experiments.md
      - Plugins and hooks: plugins.md
      - The bundle format: bundle.md
      - Reliability: reliability.md
      - results.json and config.json: results.md
      - CLI reference: cli.md
      - API reference: api.md
plugins:
  - search
  - mkdocstrings:
      handlers:
        python:
          paths: [.]
          options:
            docstring_style: google
            show_source: false
            members_order: source
            show_root_heading: true
            heading_level: 2
