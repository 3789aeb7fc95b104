"""`embody evaluate`: the Markdown evaluation report of a model bundle, with PNG figures.

What it measures (each section of report.md says how, on what data, with which settings):

1. VAE reconstruction MAE per joint (deg) on the robot dataset's held-out trajectories (its test split).
2. Smoothness of decoded latent interpolations: the largest joint step per interpolation step against the
   step of the straight joint-space line between the same decoded end points.
3. The paper's latent-feature / joint correlation heatmap: one latent vector fixed, `trials` others sampled
   from the prior, 100 interpolation steps each, every decoded joint correlated with every latent feature
   (Pearson over all trials and steps), for the bundle's VAE and for two VAEs trained here on the same short
   schedule, with and without the annealing (cached under data/, so only the first run trains them).
4. Mapper latent MAE on profile 1's held-out actions.
5. End-to-end error of the pipeline (and of the direct baseline): joint degrees, tool position (cm, through
   app.robots.kinematics) and orientation (cosine similarity of the tool's approach axes) on the held-out
   actions of profile 1 and on profiles 2-4, which the model never saw.
6. The VAE pipeline against the direct baseline on configurations absent from training: new random
   mimicable multi-joint actions (app.operator.actions.random_actions), mimicked by profile 1.
7. Correspondence sweeps (app.learning.sweeps) of the VAE pipeline and the baseline: does each mapped operator
   angle move its paired robot joint most, monotonically, without null-space wrist spin, inside the operator's
   comfortable ranges and at or beyond their edges; with issue 11's targets.
8. Reachability (app.learning.reachability): the share of held-out configurations whose tool pose some
   operator angles inside the bundle's input ranges reach (1 cm and a tool-axis cosine of 0.97, or 1 cm and
   10 deg of the full orientation), for both pipelines, where it fails, and the same over a wider set of the
   Gen3's own configurations.
9. On request (app.learning.studies): the mapping's figures (sections 4-7 in brief) with mean and range over
   training seeds of the mapper and baseline (`--seeds N`, over the bundle's VAE) or over given bundles
   (`--bundles a b c`, their reachability in section 8 too), and 10. as a function of demonstration time
   (`--data-efficiency [MINUTES ...]`).

The targets are stated with PASS/MISS and the margin. The two comparison VAEs are trained the first time and
cached.

    embody evaluate                                   # models/default.safetensors -> reports/evaluation/
    embody evaluate --bundle models/x.safetensors --out /tmp/eval --trials 2000

Modules: `run` (`evaluate`: the sections in order), `latent` (1-3), `mapping` (4-7), `reach` (8),
`spread` (9-10), `targets`, `figures`, `report` (report.md), `cli`.
"""
