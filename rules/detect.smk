rule detect:
    input:
        labels=get_labels,
        images=get_images,
    output:
        detections=f"{RESULTS}/{{site}}/detect/detections.parquet",
    log:
        f"{LOGS}/{{site}}/detect.log",
    benchmark:
        f"{BENCH}/{{site}}/detect.tsv"
    conda:
        "../envs/jointmap.yaml"
    threads: 1
    resources:
        mem_mb=1000,
        runtime=30,
    script:
        "../scripts/detect.py"
