# every path lives here; runs and multiruns land under outputs/
root_dir: ${oc.env:DDISM_ROOT,.}
output_dir: ${paths.root_dir}/outputs
