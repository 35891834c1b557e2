rule sfm:
    input:
        images=get_images,
    output:
        model=directory(f"{RESULTS}/{{site}}/sfm/model"),
        cameras=f"{RESULTS}/{{site}}/sfm/cameras.parquet",
        images=f"{RESULTS}/{{site}}/sfm/images.parquet",
        sparse=f"{RESULTS}/{{site}}/sfm/sparse.laz",
    log:
        f"{LOGS}/{{site}}/sfm.log",
    benchmark:
        f"{BENCH}/{{site}}/sfm.tsv"
    conda:
        "../envs/jointmap.yaml"
    threads: 2
    resources:
        mem_mb=8000,
        runtime=240,
    params:
        cfg=config["sfm"],
        out_dir=get_sfm_dir,
        seed=config["seed"],
    script:
        "../scripts/sfm.py"
