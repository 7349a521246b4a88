//! `facetalk convert-nphm`: original NPHM / DPHM / MonoNPHM checkpoints (`torch.save` files) to
//! the head-model safetensors every command reads, without Python (`facetalk_nphm::convert`).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use burn::prelude::Device;
use facetalk_nphm::HeadModel;
use facetalk_nphm::convert::{self, Converted};
use facetalk_tensor::{HostTensor, write_safetensors};

#[derive(clap::ValueEnum, Clone, Copy, Debug)]
pub enum Variant {
    /// DPHM / MonoNPHM: one checkpoint with `id_decoder` and `ex_decoder`.
    Backward,
    /// Released NPHM: an identity and an expression checkpoint, each with `decoder_state_dict`.
    Forward,
}

#[derive(clap::Args, Debug)]
pub struct Args {
    pub variant: Variant,
    /// backward: the checkpoint (e.g. checkpoints/checkpoint_epoch_6000.tar)
    #[arg(long)]
    pub checkpoint: Option<PathBuf>,
    /// forward: the identity-space checkpoint
    #[arg(long)]
    pub identity_checkpoint: Option<PathBuf>,
    /// forward: the expression-space checkpoint
    #[arg(long)]
    pub expression_checkpoint: Option<PathBuf>,
    /// backward: the `configs.yaml` beside the checkpoint (K, blend_std, n_hyper) [default:
    /// one found beside it, else K = 8, blend_std = 4, n_hyper = 2]
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Mean anchors, the original repository's `assets/anchors_39.npy`
    #[arg(long)]
    pub anchors: PathBuf,
    /// Also write row ROW of the identity code table as `identity_ROW.safetensors` (repeatable)
    #[arg(long, value_name = "ROW")]
    pub export_identity: Vec<usize>,
    /// Also write row ROW of the expression code table as `expression_ROW.safetensors` (repeatable)
    #[arg(long, value_name = "ROW")]
    pub export_expression: Vec<usize>,
    /// Folder for exported codes
    #[arg(long, default_value = ".")]
    pub codes_dir: PathBuf,
    #[arg(short, long)]
    pub output: PathBuf,
}

pub fn run(args: Args) -> Result<()> {
    let converted = match args.variant {
        Variant::Backward => {
            let checkpoint = args
                .checkpoint
                .as_deref()
                .context("a backward model needs --checkpoint")?;
            let config = args
                .config
                .clone()
                .or_else(|| convert::find_beside(checkpoint).0);
            convert::backward(checkpoint, config.as_deref(), &args.anchors)?
        }
        Variant::Forward => {
            let (Some(id), Some(ex)) = (&args.identity_checkpoint, &args.expression_checkpoint)
            else {
                bail!("a forward model needs --identity-checkpoint and --expression-checkpoint");
            };
            convert::forward(id, ex, &args.anchors)?
        }
    };
    // Check the rows before writing anything.
    for (rows, table, name) in tables(&args, &converted) {
        let Some(table) = table else {
            if !rows.is_empty() {
                bail!("the checkpoint has no {name} code table");
            }
            continue;
        };
        if let Some(row) = rows.iter().find(|&&r| r >= table.shape[0]) {
            bail!(
                "{name} row {row} is outside the table of {} codes",
                table.shape[0]
            );
        }
    }
    // Building the model checks every weight's shape against the inferred architecture.
    let model = facetalk_nphm::loader::from_tensor_file(&converted.file, &Device::flex())?;
    let mut names: Vec<&String> = converted.file.tensors.keys().collect();
    names.sort();
    let tensors: Vec<(&str, &HostTensor)> = names
        .iter()
        .map(|n| (n.as_str(), &converted.file.tensors[*n]))
        .collect();
    let metadata: BTreeMap<String, String> = converted.file.metadata.clone().into_iter().collect();
    write_safetensors(&args.output, &tensors, metadata)
        .with_context(|| format!("writing {}", args.output.display()))?;
    let i = model.info();
    println!(
        "wrote {}: {} model, {} tensors, identity {} / expression {}",
        args.output.display(),
        i.variant.name(),
        tensors.len(),
        i.identity_dim,
        i.expression_dim
    );
    for (rows, table, name) in tables(&args, &converted) {
        if let Some(table) = table {
            for &row in rows {
                write_code(table, row, name, &args.codes_dir)?;
            }
        }
    }
    Ok(())
}

fn tables<'a>(
    args: &'a Args,
    c: &'a Converted,
) -> [(&'a [usize], Option<&'a HostTensor>, &'static str); 2] {
    [
        (&args.export_identity, c.identity_codes.as_ref(), "identity"),
        (
            &args.export_expression,
            c.expression_codes.as_ref(),
            "expression",
        ),
    ]
}

fn write_code(table: &HostTensor, row: usize, name: &str, dir: &Path) -> Result<()> {
    let width = table.shape[1];
    let code = HostTensor::new(
        vec![width],
        table.data[row * width..(row + 1) * width].to_vec(),
    );
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    let out = dir.join(format!("{name}_{row}.safetensors"));
    write_safetensors(
        &out,
        &[(name, &code)],
        BTreeMap::from([("row".to_string(), row.to_string())]),
    )?;
    println!("wrote {}", out.display());
    Ok(())
}
