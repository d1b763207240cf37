//! Weights on the wire and on disk: host copies of tensors, safetensors encoding with the
//! model config and version in the metadata, loading into a var store, and reading the
//! online network out of a learner checkpoint.

use std::borrow::Cow;
use std::collections::HashMap;

use tch::{Device, Kind, Tensor, nn};

use super::ModelError;
use super::config::ModelConfig;

/// Metadata key holding the model config JSON in exported safetensors.
pub const META_MODEL_CONFIG: &str = "warpzone.model_config";
/// Metadata key holding the weights version.
pub const META_VERSION: &str = "warpzone.version";

/// A float32 tensor copied to host memory: what crosses threads instead of a Tensor.
#[derive(Debug, Clone, PartialEq)]
pub struct HostTensor {
    /// Parameter name, PyTorch style (`torso.conv0.weight`).
    pub name: String,
    /// Dimensions, outermost first (row-major).
    pub shape: Vec<usize>,
    /// Little-endian float32 bytes.
    pub data: Vec<u8>,
}

impl safetensors::View for &HostTensor {
    fn dtype(&self) -> safetensors::Dtype {
        safetensors::Dtype::F32
    }
    fn shape(&self) -> &[usize] {
        &self.shape
    }
    fn data(&self) -> Cow<'_, [u8]> {
        Cow::Borrowed(&self.data)
    }
    fn data_len(&self) -> usize {
        self.data.len()
    }
}

/// Copies a tensor to host float32 bytes.
pub fn tensor_to_host(name: &str, t: &Tensor) -> Result<HostTensor, ModelError> {
    let t = t
        .f_to_device(Device::Cpu)?
        .f_to_kind(Kind::Float)?
        .f_contiguous()?;
    let shape: Vec<usize> = t.size().iter().map(|&d| d as usize).collect();
    let numel = t.numel();
    let mut data = vec![0u8; numel * 4];
    t.f_copy_data_u8(&mut data, numel)?;
    // libtorch stores native-endian floats; safetensors is little-endian.
    #[cfg(target_endian = "big")]
    for c in data.chunks_exact_mut(4) {
        c.reverse();
    }
    Ok(HostTensor {
        name: name.to_owned(),
        shape,
        data,
    })
}

/// Every variable of a var store, sorted by name, copied to host.
pub fn snapshot(vs: &nn::VarStore, prefix: &str) -> Result<Vec<HostTensor>, ModelError> {
    let mut vars: Vec<(String, Tensor)> = vs.variables().into_iter().collect();
    vars.sort_by(|a, b| a.0.cmp(&b.0));
    vars.iter()
        .map(|(n, t)| tensor_to_host(&format!("{prefix}{n}"), t))
        .collect()
}

/// Encodes host tensors as a safetensors file with string metadata.
pub fn encode_safetensors(
    tensors: &[HostTensor],
    metadata: HashMap<String, String>,
) -> Result<Vec<u8>, ModelError> {
    let items = tensors.iter().map(|t| (t.name.as_str(), t));
    Ok(safetensors::serialize(items, Some(metadata))?)
}

/// Safetensors bytes for actors: the given tensors plus the model config and version.
pub fn encode_weights(
    tensors: &[HostTensor],
    config: &ModelConfig,
    version: u64,
) -> Result<Vec<u8>, ModelError> {
    let mut meta = HashMap::new();
    meta.insert(META_MODEL_CONFIG.to_owned(), config.to_json());
    meta.insert(META_VERSION.to_owned(), version.to_string());
    meta.insert("format".to_owned(), "pt".to_owned());
    encode_safetensors(tensors, meta)
}

/// Reads the model config stored in exported weights.
pub fn weights_config(bytes: &[u8]) -> Result<(ModelConfig, u64), ModelError> {
    let (_, meta) = safetensors::SafeTensors::read_metadata(bytes)?;
    let m = meta.metadata().as_ref().ok_or(ModelError::MissingConfig {
        key: META_MODEL_CONFIG,
    })?;
    let json = m.get(META_MODEL_CONFIG).ok_or(ModelError::MissingConfig {
        key: META_MODEL_CONFIG,
    })?;
    let cfg: ModelConfig = serde_json::from_str(json).map_err(ModelError::BadConfig)?;
    let version = m
        .get(META_VERSION)
        .and_then(|v| v.parse().ok())
        .unwrap_or(0);
    Ok((cfg, version))
}

/// Copies tensors named `{prefix}{var}` from safetensors bytes into a var store, refusing
/// missing, extra or mis-shaped tensors.
pub fn load_into(
    vs: &nn::VarStore,
    st: &safetensors::SafeTensors<'_>,
    prefix: &str,
    exact: bool,
) -> Result<(), ModelError> {
    let vars = vs.variables();
    for (name, var) in &vars {
        let full = format!("{prefix}{name}");
        let view = st
            .tensor(&full)
            .map_err(|_| ModelError::MissingTensor { name: full.clone() })?;
        let expected = var.size();
        let shape_ok = view.shape().len() == expected.len()
            && view
                .shape()
                .iter()
                .zip(&expected)
                .all(|(&a, &b)| a as i64 == b);
        if view.dtype() != safetensors::Dtype::F32 || !shape_ok {
            return Err(ModelError::ShapeMismatch {
                name: full,
                expected,
                got: view.shape().to_vec(),
                dtype: format!("{:?}", view.dtype()),
            });
        }
        let src = Tensor::f_from_data_size(view.data(), &expected, Kind::Float)?;
        let mut var = var.shallow_clone();
        tch::no_grad(|| var.f_copy_(&src))?;
    }
    if exact {
        for n in st.names() {
            let local = n.strip_prefix(prefix).unwrap_or(n);
            if !vars.contains_key(local) {
                return Err(ModelError::ExtraTensor { name: n.to_owned() });
            }
        }
    }
    Ok(())
}

/// Metadata key of a learner checkpoint's own JSON record (counters and the full config);
/// the online network's shape sits at `config.model` in it.
pub const META_CHECKPOINT: &str = "warpzone.checkpoint";

/// Reads weights for acting from either file a run leaves: exported weights as they are,
/// or a learner checkpoint, whose `online.*` tensors are re-encoded as exported weights.
/// Returns the exported bytes, their model config and weights version.
pub fn online_weights_from_checkpoint(
    bytes: &[u8],
) -> Result<(Vec<u8>, ModelConfig, u64), ModelError> {
    if let Ok((cfg, version)) = weights_config(bytes) {
        return Ok((bytes.to_vec(), cfg, version));
    }
    let (_, md) = safetensors::SafeTensors::read_metadata(bytes)?;
    let record = md
        .metadata()
        .as_ref()
        .and_then(|m| m.get(META_CHECKPOINT))
        .ok_or(ModelError::MissingConfig {
            key: META_MODEL_CONFIG,
        })?;
    let record: serde_json::Value = serde_json::from_str(record).map_err(ModelError::BadConfig)?;
    let model = record
        .pointer("/config/model")
        .cloned()
        .ok_or(ModelError::MissingConfig {
            key: META_CHECKPOINT,
        })?;
    let config: ModelConfig = serde_json::from_value(model).map_err(ModelError::BadConfig)?;
    let version = record
        .get("weights_version")
        .and_then(serde_json::Value::as_u64)
        .unwrap_or(0);
    let st = safetensors::SafeTensors::deserialize(bytes)?;
    let mut tensors: Vec<HostTensor> = st
        .tensors()
        .into_iter()
        .filter_map(|(name, view)| {
            name.strip_prefix("online.").map(|local| HostTensor {
                name: local.to_owned(),
                shape: view.shape().to_vec(),
                data: view.data().to_vec(),
            })
        })
        .collect();
    if tensors.is_empty() {
        return Err(ModelError::MissingTensor {
            name: "online.*".into(),
        });
    }
    tensors.sort_by(|a, b| a.name.cmp(&b.name));
    let w = encode_weights(&tensors, &config, version)?;
    Ok((w, config, version))
}
