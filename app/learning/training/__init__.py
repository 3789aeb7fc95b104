"""Training the networks of a bundle: `loop` (the optimisation loop and its DDP set-up), `vae` (the GRU-VAE),
`losses` (what the mapper minimises), `mapper` (the latent mapper, the direct baseline and the named methods),
`cli` (`embody train`)."""
