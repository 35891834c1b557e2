rule register:
    input:
        unpack(get_register_input),
    output:
        transform=f"{RESULTS}/{{site}}/register/transform.json",
        residuals=f"{RESULTS}/{{site}}/register/residuals.parquet",
        cameras=f"{RESULTS}/{{site}}/register/cameras_world.parquet",
        metrics=f"{RESULTS}/{{site}}/register/metrics.json",
    log:
        f"{LOGS}/{{site}}/register.log",
    benchmark:
        f"{BENCH}/{{site}}/register.tsv"
    conda:
        "../envs/jointmap.yaml"
    threads: 2
    resources:
        mem_mb=get_segment_mem_mb,
        runtime=60,
    params:
        cfg=config["register"],
        sfm_dir=get_sfm_dir,
        out_dir=get_register_dir,
        truth_cameras=get_truth_cameras,
        seed=config["seed"],
    script:
        "../scripts/register.py"
