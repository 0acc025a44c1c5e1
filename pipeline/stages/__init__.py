r"""The pipeline's stages, one module per make target, each a short `main(overrides)`.

    collect --> train-vae --> train-ensemble --> dagger --> eval (+ uncertainty) --> report
                                                     \--> study, sweep (fly eval's models)
    fly: the expert (or a policy) on seeded tracks, for looking

A stage calls the library (`pipeline.sim`, `pipeline.data`, `pipeline.models`,
`pipeline.closed_loop`, `pipeline.tracking`), never another stage.
"""
