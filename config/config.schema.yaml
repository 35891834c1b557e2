$schema: "https://json-schema.org/draft/2020-12/schema"
description: jointmap workflow configuration (config/config.yaml)
type: object
additionalProperties: false
properties:
  sites:
    type: string
    minLength: 1
    default: config/sites.tsv
    description: site table (TSV); relative paths in it resolve against its folder
  results:
    type: string
    minLength: 1
    default: results
    description: output folder for results/{site}/
  logs:
    type: string
    minLength: 1
    default: logs
    description: folder for per-rule logs
  benchmarks:
    type: string
    minLength: 1
    default: benchmarks
    description: folder for Snakemake benchmark tables
  seed:
    type: integer
    minimum: 0
    maximum: 4294967295
    default: 0
    description: seed for randomised steps
  ingest:
    type: object
    additionalProperties: false
    default: {}
    properties:
      outlier_k:
        type: integer
        minimum: 2
        maximum: 256
        default: 16
        description: neighbours for the statistical outlier test
      outlier_std_ratio:
        type: number
        exclusiveMinimum: 0
        maximum: 100
        default: 3.0
        description: standard deviations above the mean kNN distance that flag a point
required: [sites, results]
