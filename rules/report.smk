rule report:
    input:
        get_report_input,
    output:
        html=report(
            f"{RESULTS}/{{site}}/report/report.html",
            caption="../report/site_report.rst",
            category="Site reports",
        ),
    log:
        f"{LOGS}/{{site}}/report.log",
    benchmark:
        f"{BENCH}/{{site}}/report.tsv"
    conda:
        "../envs/jointmap.yaml"
    threads: 1
    resources:
        mem_mb=get_evaluate_mem_mb,
        runtime=30,
    params:
        results=get_site_results,
        benchmarks=get_site_benchmarks,
        site_info=get_site_info,
    script:
        "../scripts/report.py"
