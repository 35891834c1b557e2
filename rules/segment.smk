rule segment:
    input:
        unpack(get_segment_input),
    output:
        labels=f"{RESULTS}/{{site}}/segment/labels.laz",
        planes=f"{RESULTS}/{{site}}/segment/planes.parquet",
    log:
        f"{LOGS}/{{site}}/segment.log",
    benchmark:
        f"{BENCH}/{{site}}/segment.tsv"
    conda:
        "../envs/jointmap.yaml"
    threads: 2
    resources:
        mem_mb=get_segment_mem_mb,
        runtime=120,
    params:
        cfg=get_segment_config,
        slope=get_slope,
        seed=config["seed"],
    script:
        "../scripts/segment.py"
