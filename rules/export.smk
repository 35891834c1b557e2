rule export:
    input:
        labels=f"{RESULTS}/{{site}}/segment/labels.laz",
        planes=f"{RESULTS}/{{site}}/segment/planes.parquet",
        sets=f"{RESULTS}/{{site}}/analyse/sets.parquet",
    output:
        planes_csv=f"{RESULTS}/{{site}}/export/planes.csv",
        dips_csv=f"{RESULTS}/{{site}}/export/dips.csv",
        threedec=f"{RESULTS}/{{site}}/export/3dec_joints.dat",
        udec=f"{RESULTS}/{{site}}/export/udec_joints.dat",
        ply=f"{RESULTS}/{{site}}/export/planes.ply",
    log:
        f"{LOGS}/{{site}}/export.log",
    benchmark:
        f"{BENCH}/{{site}}/export.tsv"
    conda:
        "../envs/jointmap.yaml"
    threads: 1
    resources:
        mem_mb=get_evaluate_mem_mb,
        runtime=30,
    params:
        cfg=config["export"],
        slope=get_slope,
    script:
        "../scripts/export.py"
